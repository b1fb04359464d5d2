# highway-env's highway-fast-v0 (pip package highway-env), a third-party gymnasium env given its
# catastrophe by configuration alone (docs/gymnasium_envs.md): env_modules imports highway_env, which
# registers its ids; the env reports info["crashed"] on every step, and that flag is the catastrophe.
# Observations are the default Kinematics features, a (5, 5) float32 array (5 vehicles x presence,
# x, y, vx, vy) that the MLP flattens; actions are the 5 discrete meta-actions (lane left, idle, lane
# right, faster, slower). An episode lasts at most 30 policy steps (the env's own 'duration').
# The learning values are a starting point (not tuned here).
/**:
  ros__parameters:
    seed: 0
    hidden_sizes: [256, 256]
    fear_sync_interval: 100
    device: auto
    torch_threads: 1
/**/env_node:
  ros__parameters:
    env_id: highway-fast-v0
    env_modules: [highway_env]
    env_kwargs: "{}"
    max_episode_steps: 0                 # the env's own limit (duration: 30 steps)
    catastrophe: info:crashed
/**/fear_node:
  ros__parameters:
    output_dir: runs/highway  # fear.pt (danger and safe buffers) beside the agent's results
    fear_radius: 5
    danger_capacity: 100000
    safe_capacity: 100000
    buffer_policy: fifo
    fear_batch_size: 32
    fear_learning_rate: 0.001
    fear_warmup_steps: 0
    holdout_fraction: 0.05
/**/agent_node:
  ros__parameters:
    fear_factor: 1.0
    phase_in_steps: 10000
    gamma: 0.8
    learning_rate: 0.0005
    optimizer: adam
    batch_size: 32
    replay_capacity: 15000
    learning_starts: 200
    train_frequency: 1
    target_update_interval: 50
    epsilon_start: 1.0
    epsilon_end: 0.05
    epsilon_decay_steps: 6000
    max_grad_norm: 10.0
    double_dqn: false
    total_steps: 20000
    checkpoint_interval: 5000
    output_dir: runs/highway
