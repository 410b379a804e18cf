# DQN with the paper's (CleanRL's) Q-network: 2 ReLU hidden layers of 120 and 84 units.
# Source: the appendix of Wong et al., arXiv:2402.06912 (2024), Table "DQN architecture" and "DQN hyperparameters" (CleanRL defaults); budgets from Table "stats".
# Use with rl-zoo3: python -m rl_zoo3.train --algo dqn --env <env> -conf hyperparams/baselines/dqn.yml

CartPole-v1:
  n_timesteps: !!float 5e+05
  policy: 'MlpPolicy'
  learning_rate: !!float 2.5e-4
  gamma: 0.99
  buffer_size: 10000
  target_update_interval: 500
  batch_size: 128
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.05
  exploration_fraction: 0.5
  policy_kwargs: "dict(net_arch=[120, 84], activation_fn=nn.ReLU)"

Acrobot-v1:
  n_timesteps: !!float 5e+05
  policy: 'MlpPolicy'
  learning_rate: !!float 2.5e-4
  gamma: 0.99
  buffer_size: 10000
  target_update_interval: 500
  batch_size: 128
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.05
  exploration_fraction: 0.5
  policy_kwargs: "dict(net_arch=[120, 84], activation_fn=nn.ReLU)"

LunarLander-v3:
  n_timesteps: !!float 5e+05
  policy: 'MlpPolicy'
  learning_rate: !!float 2.5e-4
  gamma: 0.99
  buffer_size: 10000
  target_update_interval: 500
  batch_size: 128
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.05
  exploration_fraction: 0.5
  policy_kwargs: "dict(net_arch=[120, 84], activation_fn=nn.ReLU)"

ALE/Atlantis-v5:
  n_timesteps: !!float 2e+07
  policy: 'MlpPolicy'
  learning_rate: !!float 2.5e-4
  gamma: 0.99
  buffer_size: 10000
  target_update_interval: 500
  batch_size: 128
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.05
  exploration_fraction: 0.5
  policy_kwargs: "dict(net_arch=[120, 84], activation_fn=nn.ReLU)"
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

ALE/BeamRider-v5:
  n_timesteps: !!float 2e+07
  policy: 'MlpPolicy'
  learning_rate: !!float 2.5e-4
  gamma: 0.99
  buffer_size: 10000
  target_update_interval: 500
  batch_size: 128
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.05
  exploration_fraction: 0.5
  policy_kwargs: "dict(net_arch=[120, 84], activation_fn=nn.ReLU)"
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

ALE/Boxing-v5:
  n_timesteps: !!float 2e+07
  policy: 'MlpPolicy'
  learning_rate: !!float 2.5e-4
  gamma: 0.99
  buffer_size: 10000
  target_update_interval: 500
  batch_size: 128
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.05
  exploration_fraction: 0.5
  policy_kwargs: "dict(net_arch=[120, 84], activation_fn=nn.ReLU)"
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

ALE/CrazyClimber-v5:
  n_timesteps: !!float 2e+07
  policy: 'MlpPolicy'
  learning_rate: !!float 2.5e-4
  gamma: 0.99
  buffer_size: 10000
  target_update_interval: 500
  batch_size: 128
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.05
  exploration_fraction: 0.5
  policy_kwargs: "dict(net_arch=[120, 84], activation_fn=nn.ReLU)"
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

ALE/Enduro-v5:
  n_timesteps: !!float 2e+07
  policy: 'MlpPolicy'
  learning_rate: !!float 2.5e-4
  gamma: 0.99
  buffer_size: 10000
  target_update_interval: 500
  batch_size: 128
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.05
  exploration_fraction: 0.5
  policy_kwargs: "dict(net_arch=[120, 84], activation_fn=nn.ReLU)"
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

ALE/Pong-v5:
  n_timesteps: !!float 2e+07
  policy: 'MlpPolicy'
  learning_rate: !!float 2.5e-4
  gamma: 0.99
  buffer_size: 10000
  target_update_interval: 500
  batch_size: 128
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.05
  exploration_fraction: 0.5
  policy_kwargs: "dict(net_arch=[120, 84], activation_fn=nn.ReLU)"
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

ALE/Qbert-v5:
  n_timesteps: !!float 2e+07
  policy: 'MlpPolicy'
  learning_rate: !!float 2.5e-4
  gamma: 0.99
  buffer_size: 10000
  target_update_interval: 500
  batch_size: 128
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.05
  exploration_fraction: 0.5
  policy_kwargs: "dict(net_arch=[120, 84], activation_fn=nn.ReLU)"
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

ALE/Seaquest-v5:
  n_timesteps: !!float 2e+07
  policy: 'MlpPolicy'
  learning_rate: !!float 2.5e-4
  gamma: 0.99
  buffer_size: 10000
  target_update_interval: 500
  batch_size: 128
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.05
  exploration_fraction: 0.5
  policy_kwargs: "dict(net_arch=[120, 84], activation_fn=nn.ReLU)"
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

ALE/SpaceInvaders-v5:
  n_timesteps: !!float 2e+07
  policy: 'MlpPolicy'
  learning_rate: !!float 2.5e-4
  gamma: 0.99
  buffer_size: 10000
  target_update_interval: 500
  batch_size: 128
  exploration_initial_eps: 1.0
  exploration_final_eps: 0.05
  exploration_fraction: 0.5
  policy_kwargs: "dict(net_arch=[120, 84], activation_fn=nn.ReLU)"
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper
