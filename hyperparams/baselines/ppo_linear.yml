# PPO* (linear): linear actor and linear critic.
# Source: the appendix of Wong et al., arXiv:2402.06912 (2024), Table "PPO Hyperparameters", with linear actor and critic (no hidden layer); budgets from Table "stats".
# Use with rl-zoo3: python -m rl_zoo3.train --algo ppo --env <env> -conf hyperparams/baselines/ppo_linear.yml

CartPole-v1:
  n_timesteps: !!float 5e+05
  policy: 'MlpPolicy'
  n_steps: 128
  batch_size: 32
  clip_range: 0.2
  gamma: 0.99
  gae_lambda: 0.95
  policy_kwargs: "dict(net_arch=dict(pi=[], vf=[]), activation_fn=nn.Tanh)"

Acrobot-v1:
  n_timesteps: !!float 5e+05
  policy: 'MlpPolicy'
  n_steps: 128
  batch_size: 32
  clip_range: 0.2
  gamma: 0.99
  gae_lambda: 0.95
  policy_kwargs: "dict(net_arch=dict(pi=[], vf=[]), activation_fn=nn.Tanh)"

LunarLander-v3:
  n_timesteps: !!float 5e+05
  policy: 'MlpPolicy'
  n_steps: 128
  batch_size: 32
  clip_range: 0.2
  gamma: 0.99
  gae_lambda: 0.95
  policy_kwargs: "dict(net_arch=dict(pi=[], vf=[]), activation_fn=nn.Tanh)"

Pendulum-v1:
  n_timesteps: !!float 5e+05
  policy: 'MlpPolicy'
  n_steps: 128
  batch_size: 32
  clip_range: 0.2
  gamma: 0.99
  gae_lambda: 0.95
  policy_kwargs: "dict(net_arch=dict(pi=[], vf=[]), activation_fn=nn.Tanh)"

BipedalWalker-v3:
  n_timesteps: !!float 2e+06
  policy: 'MlpPolicy'
  n_steps: 128
  batch_size: 32
  clip_range: 0.2
  gamma: 0.99
  gae_lambda: 0.95
  policy_kwargs: "dict(net_arch=dict(pi=[], vf=[]), activation_fn=nn.Tanh)"

Swimmer-v4:
  n_timesteps: !!float 5e+05
  policy: 'MlpPolicy'
  n_steps: 2048
  batch_size: 64
  clip_range: 0.2
  gamma: 0.99
  gae_lambda: 0.95
  policy_kwargs: "dict(net_arch=dict(pi=[], vf=[]), activation_fn=nn.Tanh)"

HalfCheetah-v4:
  n_timesteps: !!float 3e+06
  policy: 'MlpPolicy'
  n_steps: 2048
  batch_size: 64
  clip_range: 0.2
  gamma: 0.99
  gae_lambda: 0.95
  policy_kwargs: "dict(net_arch=dict(pi=[], vf=[]), activation_fn=nn.Tanh)"

Hopper-v4:
  n_timesteps: !!float 1e+06
  policy: 'MlpPolicy'
  n_steps: 2048
  batch_size: 64
  clip_range: 0.2
  gamma: 0.99
  gae_lambda: 0.95
  policy_kwargs: "dict(net_arch=dict(pi=[], vf=[]), activation_fn=nn.Tanh)"

Walker2d-v4:
  n_timesteps: !!float 2e+06
  policy: 'MlpPolicy'
  n_steps: 2048
  batch_size: 64
  clip_range: 0.2
  gamma: 0.99
  gae_lambda: 0.95
  policy_kwargs: "dict(net_arch=dict(pi=[], vf=[]), activation_fn=nn.Tanh)"

Ant-v4:
  n_timesteps: !!float 1e+07
  policy: 'MlpPolicy'
  n_steps: 2048
  batch_size: 64
  clip_range: 0.2
  gamma: 0.99
  gae_lambda: 0.95
  policy_kwargs: "dict(net_arch=dict(pi=[], vf=[]), activation_fn=nn.Tanh)"

Humanoid-v4:
  n_timesteps: !!float 1e+07
  policy: 'MlpPolicy'
  n_steps: 2048
  batch_size: 64
  clip_range: 0.2
  gamma: 0.99
  gae_lambda: 0.95
  policy_kwargs: "dict(net_arch=dict(pi=[], vf=[]), activation_fn=nn.Tanh)"
