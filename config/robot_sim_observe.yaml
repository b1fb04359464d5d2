# Observe mode: fear_node learns F(s) and F(s, u) from a robot that something else drives.
# robot_sim_node is the robot, wander_node the controller (drives forward, turns at random, ignores
# obstacles: it knows nothing about fear), fear_node samples the robot's state_topics, its executed
# cmd_vel and its bumper on a 10 Hz clock of /clock time. No agent_node, no env_node. The run plan
# starts robot_sim_node, wander_node and fear_node; --steps is fear_node's observe_ticks.
# On your own robot: drop the robot_sim_node and wander_node sections, point state_topics,
# catastrophe_rule and command_topic at your stack's topics (docs/robots.md, "Learning from any controller").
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
    rate_hz: 10.0
    real_time_factor: 1.0        # 0 = as fast as possible
    cmd_timeout_s: 0.5
    auto_reset_after_s: 1.0      # nobody calls 'reset' here: the robot resets itself 1 s after a crash
    publish_clock: true
    scan_noise_std: 0.01
/**/wander_node:
  ros__parameters:
    use_sim_time: true
    seed: 0
    rate_hz: 10.0
    command_topic: cmd_vel
    forward_speed: 0.25
    turn_speed: 1.5
    mean_forward_ticks: 20.0
    mean_turn_ticks: 5.0
/**/fear_node:
  ros__parameters:
    use_sim_time: true
    learn_from: observe
    observe_ticks: 0             # 0: until stopped (fear-ros launch --steps N sets it)
    record_sources: [""]         # one robot in this namespace; [robot1, robot2, ...] for a fleet
    control_rate_hz: 10.0
    max_state_age_s: 0.5
    state_topics: '[{"topic": "scan", "type": "sensor_msgs/msg/LaserScan", "num_beams": 24}, {"topic": "odom", "type": "nav_msgs/msg/Odometry", "fields": ["x", "y", "cos_yaw", "sin_yaw", "vx", "vyaw"]}]'
    catastrophe_rule: '{"kind": "bool_topic", "topic": "bumper"}'
    command_topic: cmd_vel
    command_timeout_s: 0.5
    fear_radius: 10              # k_r in ticks: 1 s at 10 Hz
    fear_learning_rate: 0.001
    holdout_fraction: 0.05
    command_fear: true
    command_encoding: twist
    command_max_linear_x: 0.5    # robot_sim_node's max_linear_speed
    command_max_angular_z: 2.0   # robot_sim_node's max_angular_speed
    output_dir: runs/robot_sim_observe
