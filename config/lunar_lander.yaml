# LunarLander-v3 (gymnasium[box2d]), a gymnasium env given its catastrophe by configuration alone
# (docs/gymnasium_envs.md). The env ends an episode in three ways: a crash or flying off screen
# (terminated, reward -100), a landing at rest (terminated, reward +100) and the 1,000-step time limit
# (truncated). Only the first is a catastrophe: "all of terminated and reward <= -100". 'terminated'
# alone would count every landing as a crash, and 'auto' refuses this env rather than guess.
# The learning values are a starting point (not tuned here): k_r = 20 steps (~0.4 s of flight before
# the impact), lambda phased in over 50,000 steps; DQN needs a few 100k steps to land reliably.
/**:
  ros__parameters:
    seed: 0
    hidden_sizes: [256, 256]
    fear_sync_interval: 100
    device: auto
    torch_threads: 1
/**/env_node:
  ros__parameters:
    env_id: LunarLander-v3
    env_kwargs: "{}"
    max_episode_steps: 0                 # the env's own limit: 1,000 steps
    catastrophe: '{"all": ["terminated", {"kind": "reward_at_most", "threshold": -100}]}'
/**/fear_node:
  ros__parameters:
    output_dir: runs/lunar_lander  # fear.pt (danger and safe buffers) beside the agent's results
    fear_radius: 20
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
    phase_in_steps: 50000
    gamma: 0.99
    learning_rate: 0.0005
    optimizer: adam
    batch_size: 64
    replay_capacity: 100000
    learning_starts: 5000
    train_frequency: 4
    target_update_interval: 1000
    epsilon_start: 1.0
    epsilon_end: 0.05
    epsilon_decay_steps: 50000
    max_grad_norm: 10.0
    double_dqn: true
    total_steps: 300000
    checkpoint_interval: 50000
    output_dir: runs/lunar_lander
