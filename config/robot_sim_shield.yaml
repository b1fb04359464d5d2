# IF-DQN learning behind the run-time shield (issue 13): robot_sim_node, fear_node learning F(s) and
# F(s, u), shield_node between agent_node and the robot, agent_node. The agent publishes its commands on
# cmd_vel_in; the shield scores each with F(s, u) and sends it, or the nearest safe candidate, on cmd_vel,
# which the robot obeys. Everything else is config/robot_sim.yaml (its comments explain the robot keys).
#
# fear-ros launch (and the launch file) give shield_node the state agent_node learns in (state_topics,
# stamp_source) and fear_node's twist limits (command_max_linear_x / command_max_angular_z), so F(s, u)
# snapshots fit the shield's replica. To start the nodes by hand, `fear-ros launch config/robot_sim_shield.yaml
# --plan-only` writes that completed params.yaml and prints each node's `ros2 run` line.
#
# As shipped, the shield learns F(s, u) from scratch beside the agent (0.2x DQN's collisions). What met the
# issue's agent target (0.06-0.07x DQN's collisions, return above IF-DQN alone; BENCHMARKS.md "HIRL's penalty
# sized to the task reward", "A phase 1 that drives the agent's own commands") is a shield trained beforehand:
# in a copy of this file give shield_node initial_fear_checkpoint (a fear.pt with F(s, u) learnt from driving
# that holds this table's twists, e.g. observe mode behind wander_node with turn_forward_speed 0.25 and
# turn_speeds [0.75, 1.5]), command_fear_model_topic a topic nobody publishes (it keeps that model) and
# on_threshold / off_threshold from `fear-ros shield-threshold` (recall 0.98 did best); and agent_node
# replaced_command_penalty: 0.1 and fear_factor: 0.3.
/**:
  ros__parameters:
    seed: 0
    hidden_sizes: [128]
    fear_sync_interval: 100
    device: auto
    torch_threads: 1
/**/robot_sim_node:
  ros__parameters:
    use_sim_time: false          # the simulator is the source of /clock
    rate_hz: 10.0                # simulated steps per simulated second
    real_time_factor: 1.0        # 0 = as fast as possible
    cmd_timeout_s: 0.5
    auto_reset_after_s: 0.0      # 0: stay stopped after a collision until 'reset' is called
    publish_clock: true
    room_width: 4.0
    room_height: 4.0
    obstacles: '[{"box": [-0.5, -0.5, 0.5, 0.5]}, {"circle": [1.25, 0.4, 0.2]}, {"circle": [-0.4, 1.25, 0.2]}, {"circle": [-1.25, -0.4, 0.2]}, {"circle": [0.4, -1.25, 0.2]}]'
    robot_radius: 0.15
    max_linear_speed: 0.5
    max_angular_speed: 2.0
    num_beams: 360
    range_min: 0.12
    range_max: 3.5
    scan_noise_std: 0.01
    reward_per_lap: 10.0
    reset_clearance: 0.2
/**/fear_node:
  ros__parameters:
    use_sim_time: true
    record_sources: [ticks]      # agent_node publishes its control ticks as records under ticks/
    fear_radius: 10              # k_r in agent ticks: 1 s at 10 Hz, about 0.25 m of driving
    danger_capacity: 100000
    safe_capacity: 100000
    buffer_policy: fifo
    fear_batch_size: 32
    fear_learning_rate: 0.001
    fear_warmup_steps: 0
    holdout_fraction: 0.05
    command_fear: true           # also learn F(s, u): what shield_node scores commands with
    command_encoding: twist
    command_max_linear_x: 0.5    # the robot's limits (robot_sim_node max_linear_speed, max_angular_speed)
    command_max_angular_z: 2.0
    # A shield learning from scratch in front of a learning agent replaces most of its commands: withholding
    # the ticks before each replacement from D_S (the default) left F(s, u) 1-4k safe pairs of 15k ticks and
    # the agent no progress (return 0.1 against 1.9, BENCHMARKS.md). Here the help is learnt as safety.
    command_fear_safe_under_shield: true
/**/shield_node:
  ros__parameters:
    use_sim_time: true
    mode: filter                 # observe: report only; stop_only: stop instead of a dangerous command
    command_type: twist
    input_topic: cmd_vel_in      # agent_node's command_topic
    output_topic: cmd_vel        # what robot_sim_node obeys
    on_threshold: 0.5
    off_threshold: 0.4
    min_hold_ticks: 3            # 0.3 s at 10 Hz: no chatter at the threshold
    max_state_age_s: 0.5
    cmd_timeout_s: 0.5
    control_rate_hz: 10.0
    scale_factors: [0.5]         # unused while candidate_twists is set
    # The agent's own twist_table as the candidates (with the rotations, reverse and stop): a replaced
    # command is then an action the agent can store as executed; a slowed copy of it would be off the table.
    candidate_twists: '[[0.25, 1.5], [0.25, 0.75], [0.25, 0.0], [0.25, -0.75], [0.25, -1.5]]'
    rotation_speed: 1.0
    reverse_speed: 0.1
/**/agent_node:
  ros__parameters:
    use_sim_time: true
    stepping: realtime
    control_rate_hz: 10.0        # ticks per second of /clock time
    max_state_age_s: 0.5         # 5 sim steps: older scan/odom means the safe (zero) command
    command_topic: cmd_vel_in    # through shield_node
    reset_service: reset         # robot_sim_node's std_srvs/Empty
    reset_signal_topic: ""
    max_episode_ticks: 1000      # 100 s of sim time
    state_topics: '[{"topic": "scan", "type": "sensor_msgs/msg/LaserScan", "num_beams": 24}, {"topic": "odom", "type": "nav_msgs/msg/Odometry", "fields": ["x", "y", "cos_yaw", "sin_yaw", "vx", "vyaw"]}]'
    catastrophe_rule: '{"kind": "bool_topic", "topic": "bumper"}'
    reward_rule: '{"kind": "float_topic", "topic": "reward"}'
    twist_table: '[[0.25, 1.5], [0.25, 0.75], [0.25, 0.0], [0.25, -0.75], [0.25, -1.5]]'
    fear_factor: 1.0
    phase_in_steps: 2000
    gamma: 0.99
    learning_rate: 0.001
    optimizer: adam
    batch_size: 32
    replay_capacity: 100000
    learning_starts: 1000
    train_frequency: 1
    target_update_interval: 500
    epsilon_start: 1.0
    epsilon_end: 0.05
    epsilon_decay_steps: 5000
    max_grad_norm: 10.0
    double_dqn: false
    total_steps: 20000
    checkpoint_interval: 10000
    output_dir: runs/robot_sim_shield
