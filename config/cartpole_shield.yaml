# CartPole-v0 behind the discrete run-time shield (issue 13): config/cartpole.yaml plus fear_node learning
# F(s, u) over the two actions and shield_node between agent_node and env_node. The agent publishes on
# action_in; the shield scores each action with F(s, u) in the observation of the record it answers (it
# takes step_record too) and sends it, or the other action when that one is safe (else the less
# dangerous), on action, where env_node steps. Records carry the executed action, so the agent's replay
# and F(s, u) learn what was executed.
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
    output_dir: runs/cartpole_shield  # fear.pt (danger and safe buffers) beside the agent's results
    fear_radius: 20
    danger_capacity: 100000
    safe_capacity: 100000
    buffer_policy: fifo
    fear_batch_size: 32
    fear_learning_rate: 0.001
    fear_warmup_steps: 0
    holdout_fraction: 0.05
    command_fear: true           # also learn F(s, u) over the actions: what shield_node scores them with
    command_encoding: discrete
/**/shield_node:
  ros__parameters:
    mode: filter                 # observe: report only; stop_only: send safe_action instead
    command_type: action         # std_msgs/Int32; the candidates are the action set
    input_topic: action_in       # agent_node's action_topic (fear-ros launch sets it)
    output_topic: action         # where env_node steps
    state_topics: '[{"topic": "observation", "type": "std_msgs/msg/Float32MultiArray", "size": 4}]'  # its size
    stamp_source: receive
    num_actions: 2
    safe_action: 0               # fail-safes (no F(s, u) yet: fear_node publishes one at start) push left
    on_threshold: 0.9            # above an untrained F(s, u) (about 0.5 everywhere); at 0.5 on CartPole it fired
    off_threshold: 0.8           # at random, episodes stayed under k_r and F(s, u) never got a safe pair to learn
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
    output_dir: runs/cartpole_shield
