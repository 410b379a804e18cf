# SAC* (linear): linear actor and critics.
# SB3's SAC has one learning rate for actor and critics: 3e-4 (the paper's policy rate; its Q rate was 1e-3).
# target_entropy 'auto' = -dim(action space), as in the paper.
# Source: the appendix of Wong et al., arXiv:2402.06912 (2024), Table "SAC hyperparameters", with linear actor and critics (no hidden layer); budgets from Table "stats".
# Use with rl-zoo3: python -m rl_zoo3.train --algo sac --env <env> -conf hyperparams/baselines/sac_linear.yml

Pendulum-v1:
  n_timesteps: !!float 5e+05
  policy: 'MlpPolicy'
  learning_rate: !!float 3e-4
  gamma: 0.99
  buffer_size: 1000000
  batch_size: 256
  ent_coef: 'auto'
  target_entropy: 'auto'
  tau: 0.005
  target_update_interval: 1
  policy_kwargs: "dict(net_arch=[], activation_fn=nn.ReLU)"

Swimmer-v4:
  n_timesteps: !!float 5e+05
  policy: 'MlpPolicy'
  learning_rate: !!float 3e-4
  gamma: 0.99
  buffer_size: 1000000
  batch_size: 256
  ent_coef: 'auto'
  target_entropy: 'auto'
  tau: 0.005
  target_update_interval: 1
  policy_kwargs: "dict(net_arch=[], activation_fn=nn.ReLU)"

HalfCheetah-v4:
  n_timesteps: !!float 3e+06
  policy: 'MlpPolicy'
  learning_rate: !!float 3e-4
  gamma: 0.99
  buffer_size: 1000000
  batch_size: 256
  ent_coef: 'auto'
  target_entropy: 'auto'
  tau: 0.005
  target_update_interval: 1
  policy_kwargs: "dict(net_arch=[], activation_fn=nn.ReLU)"

Hopper-v4:
  n_timesteps: !!float 1e+06
  policy: 'MlpPolicy'
  learning_rate: !!float 3e-4
  gamma: 0.99
  buffer_size: 1000000
  batch_size: 256
  ent_coef: 'auto'
  target_entropy: 'auto'
  tau: 0.005
  target_update_interval: 1
  policy_kwargs: "dict(net_arch=[], activation_fn=nn.ReLU)"

Walker2d-v4:
  n_timesteps: !!float 2e+06
  policy: 'MlpPolicy'
  learning_rate: !!float 3e-4
  gamma: 0.99
  buffer_size: 1000000
  batch_size: 256
  ent_coef: 'auto'
  target_entropy: 'auto'
  tau: 0.005
  target_update_interval: 1
  policy_kwargs: "dict(net_arch=[], activation_fn=nn.ReLU)"

Ant-v4:
  n_timesteps: !!float 1e+07
  policy: 'MlpPolicy'
  learning_rate: !!float 3e-4
  gamma: 0.99
  buffer_size: 1000000
  batch_size: 256
  ent_coef: 'auto'
  target_entropy: 'auto'
  tau: 0.005
  target_update_interval: 1
  policy_kwargs: "dict(net_arch=[], activation_fn=nn.ReLU)"

Humanoid-v4:
  n_timesteps: !!float 1e+07
  policy: 'MlpPolicy'
  learning_rate: !!float 3e-4
  gamma: 0.99
  buffer_size: 1000000
  batch_size: 256
  ent_coef: 'auto'
  target_entropy: 'auto'
  tau: 0.005
  target_update_interval: 1
  policy_kwargs: "dict(net_arch=[], activation_fn=nn.ReLU)"
