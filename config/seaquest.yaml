# Atari Seaquest (Lipton et al., Sec. 5.2): k_r = 5, lambda = 0.5; DQN settings from the authors' code
# (zackchase/intrinsic-fear-dqn): RMSProp 2.5e-4, replay 400k, learning starts 20k, target 10k,
# train every 4, epsilon 1 -> 0.1 over 1M, reward clip 1, 30 no-ops, fear batches 16 + 16,
# fear warm-up 20k, lambda phased in over 1M. Nature-DQN CNN on 84x84x4 frames.
# Memory: each frame is stored once (core/frame_store.py): ~7 KB per transition, 2.7 GiB for the full
# 400k replay, 2 GiB for the danger and safe buffers (BENCHMARKS.md, Atari buffers).
/**:
  ros__parameters:
    seed: 0
    hidden_sizes: [512]
    fear_sync_interval: 1000
    device: auto
    torch_threads: 1
/**/env_node:
  ros__parameters:
    env_id: ALE/Seaquest-v5
    env_kwargs: "{}"
    max_episode_steps: 0
    catastrophe: auto
    reward_clip: 1.0
    noop_max: 30
    repeat_action_probability: 0.25
/**/fear_node:
  ros__parameters:
    output_dir: runs/seaquest  # fear.pt (danger and safe buffers) beside the agent's results
    fear_radius: 5
    danger_capacity: 100000
    safe_capacity: 100000
    buffer_policy: fifo
    fear_batch_size: 32
    fear_train_frequency: 4  # the authors' code trains F in its Q update: once per 4 env steps
    fear_update_thread: true  # in process (fear-ros train): F's CNN update on a second core, same results
    fear_learning_rate: 0.00025
    fear_warmup_steps: 20000
    holdout_fraction: 0.02
/**/agent_node:
  ros__parameters:
    fear_factor: 0.5
    phase_in_steps: 1000000
    gamma: 0.99
    learning_rate: 0.00025
    optimizer: rmsprop
    batch_size: 32
    replay_capacity: 400000
    learning_starts: 20000
    train_frequency: 4
    target_update_interval: 10000
    epsilon_start: 1.0
    epsilon_end: 0.1
    epsilon_decay_steps: 1000000
    max_grad_norm: 10.0
    double_dqn: false
    catastrophe_is_terminal: true
    total_steps: 10000000
    checkpoint_interval: 100000
    output_dir: runs/seaquest
