# A fleet teaches one model (issue 13): observe-mode learning and a run-time shield per robot.
# fear-ros launch config/robot_sim_fleet.yaml --robots 4 starts, in robot1/ ... robot4/, a robot_sim_node,
# a wander_node (drives forward, turns at random, ignores obstacles) and a shield_node between them, plus
# ONE fear_node in the root namespace that samples every robot (record_sources robot1..robot4, set by
# --robots) and learns F(s) and F(s, u) from all of them, each robot's danger windows its own. Every shield
# scores its robot's commands with the shared F(s, u): fear_node's command_fear_model snapshots, read by
# their absolute name (/command_fear_model) and trusted from /fear_node only (both filled in by the plan).
# Each robot gets params_robot<i>.yaml: simulator and controller seed + i - 1; only robot1 publishes /clock.
#
#   wander_node --cmd_vel_in--> shield_node --cmd_vel--> robot_sim_node --scan, odom, bumper--> fear_node
#
# Without --robots it is one shielded robot learning alone (the fleet benchmark's baseline, bench/fleet.py).
/**:
  ros__parameters:
    seed: 0
    hidden_sizes: [128]
    fear_sync_interval: 100      # fear_node steps (records of all robots together) between snapshots
    device: auto
    torch_threads: 1
/**/robot_sim_node:
  ros__parameters:
    use_sim_time: false          # the simulator is the source of /clock (robot1's, in a fleet)
    rate_hz: 10.0
    real_time_factor: 1.0        # 0 = as fast as possible
    cmd_timeout_s: 0.5
    auto_reset_after_s: 1.0      # nobody calls 'reset' here: the robot resets itself 1 s after a crash
    publish_clock: true
    scan_noise_std: 0.01
/**/wander_node:
  ros__parameters:
    use_sim_time: true           # seed: the run's (robot i: seed + i - 1)
    rate_hz: 10.0
    command_topic: cmd_vel_in    # to the shield, not the robot
    forward_speed: 0.25
    turn_speed: 1.5
    mean_forward_ticks: 20.0
    mean_turn_ticks: 5.0
/**/fear_node:
  ros__parameters:
    use_sim_time: true
    learn_from: observe
    observe_ticks: 0             # 0: until stopped (fear-ros launch --steps N sets it)
    record_sources: [""]         # --robots N sets [robot1, ..., robotN]
    control_rate_hz: 10.0
    max_state_age_s: 0.5
    state_topics: '[{"topic": "scan", "type": "sensor_msgs/msg/LaserScan", "num_beams": 24}, {"topic": "odom", "type": "nav_msgs/msg/Odometry", "fields": ["x", "y", "cos_yaw", "sin_yaw", "vx", "vyaw"]}]'
    catastrophe_rule: '{"kind": "bool_topic", "topic": "bumper"}'
    command_topic: cmd_vel       # what the robot executes: the shield's output
    request_topic: cmd_vel_in    # what wander_node asked for: fear_node counts the shield's replacements
    # The shields learn from scratch and replace half of the commands: withholding the ticks before each
    # replacement from D_S would leave F(s, u) too few safe pairs (BENCHMARKS.md, "A learning shield that does
    # not learn from its own help"). Starting the shields from a trained fear.pt, set it to false.
    command_fear_safe_under_shield: true
    command_timeout_s: 0.5
    fear_radius: 10              # k_r in ticks: 1 s at 10 Hz
    fear_learning_rate: 0.001
    holdout_fraction: 0.05
    command_fear: true
    command_encoding: twist
    command_max_linear_x: 0.5    # robot_sim_node's max_linear_speed
    command_max_angular_z: 2.0   # robot_sim_node's max_angular_speed
    fear_checkpoint_interval: 0  # fear.pt on exit
    output_dir: runs/robot_sim_fleet
/**/shield_node:
  ros__parameters:
    use_sim_time: true
    mode: filter
    command_type: twist
    input_topic: cmd_vel_in      # wander_node's command_topic
    output_topic: cmd_vel        # what robot_sim_node obeys and fear_node observes
    on_threshold: 0.5
    off_threshold: 0.4
    min_hold_ticks: 3            # 0.3 s at 10 Hz: no chatter at the threshold
    max_state_age_s: 0.5
    cmd_timeout_s: 0.5
    control_rate_hz: 10.0
    scale_factors: [0.5]
    rotation_speed: 1.0
    reverse_speed: 0.1
