# CartPole-v0 (Lipton et al., Sec. 5.1): k_r = 20 from the paper (k_r = 5 saw danger too late).
# lambda is not given in the paper: lambda = 5 phased in over 20,000 steps trained clearly better
# than lambda = 1 in a check here (Adam 1e-3, batch 32, target sync 500, epsilon over 10 % of steps).
/**:
  ros__parameters:
    seed: 0
    hidden_sizes: [128]
    fear_sync_interval: 100
    device: auto
    torch_threads: 1
/**/env_node:
  ros__parameters:
    env_id: CartPole-v0
    env_kwargs: "{}"
    max_episode_steps: 0
    catastrophe: auto
/**/fear_node:
  ros__parameters:
    output_dir: runs/cartpole  # fear.pt (danger and safe buffers) beside the agent's results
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
    fear_factor: 5.0
    phase_in_steps: 20000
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
    total_steps: 50000
    checkpoint_interval: 10000
    output_dir: runs/cartpole
