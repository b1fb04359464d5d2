# A simulated mobile robot (robot_sim_node) in place of env_node: fear_node and agent_node see only
# robot topics (scan, odom, bumper, reward, cmd_vel, /clock, the reset service), as on a real robot.
#
# The robot interface keys in /**/agent_node are JSON strings read by fear_ros.rules.robot (docs/rules.md):
#   state_topics      list of state parts {"topic", "type", <adapter options>}; the state vector is
#                     their concatenation in this order (here 24 laser sectors + 6 odometry values = 30)
#   catastrophe_rule  {"kind": "bool_topic", "topic": ...}, {"kind": "min_range_below", "topic": ...,
#                     "radius": metres} or {"kind": "state", "index": i, "above" | "below": x}; a list of
#                     them (any) or {"all": [...]}; latched between agent ticks
#   reward_rule       {"kind": "float_topic", "topic": ...} (sum since the last tick),
#                     {"kind": "forward_speed", "topic": ..., "scale": s} or
#                     {"kind": "angular_progress", "topic": ..., "center": [x, y], "reward_per_lap": r}
#   twist_table       list of [linear_x m/s, angular_z rad/s], one per discrete action
# stepping, control_rate_hz, max_state_age_s, command_topic, reset_service, reset_signal_topic and
# max_episode_ticks are agent_node's real-time options (fear_ros/nodes/agent_node.py).
# The learning values below are placeholders until the real-time benchmark tunes them.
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
/**/agent_node:
  ros__parameters:
    use_sim_time: true
    stepping: realtime
    control_rate_hz: 10.0        # ticks per second of /clock time
    max_state_age_s: 0.5         # 5 sim steps: older scan/odom means the safe (zero) command
    command_topic: cmd_vel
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
    output_dir: runs/robot_sim
