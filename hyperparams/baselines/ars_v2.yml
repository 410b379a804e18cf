# ARS-V2 (sb3-contrib ARS with top directions and observation normalization), the paper's ARS baseline.
# Source: the appendix of Wong et al., arXiv:2402.06912 (2024), Table "ARS hyperparameters" (alpha = learning_rate, nu = delta_std, N = n_delta, b = n_top); budgets from Table "stats".
# Use with rl-zoo3: python -m rl_zoo3.train --algo ars --env <env> -conf hyperparams/baselines/ars_v2.yml

CartPole-v1:
  n_timesteps: !!float 5e+05
  policy: 'LinearPolicy'
  learning_rate: 0.02
  delta_std: 0.05
  n_delta: 8
  n_top: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"

Acrobot-v1:
  n_timesteps: !!float 5e+05
  policy: 'LinearPolicy'
  learning_rate: 0.02
  delta_std: 0.05
  n_delta: 8
  n_top: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"

Pendulum-v1:
  n_timesteps: !!float 5e+05
  policy: 'LinearPolicy'
  learning_rate: 0.02
  delta_std: 0.05
  n_delta: 8
  n_top: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"

LunarLander-v3:
  n_timesteps: !!float 5e+05
  policy: 'LinearPolicy'
  learning_rate: 0.02
  delta_std: 0.05
  n_delta: 8
  n_top: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"

BipedalWalker-v3:
  n_timesteps: !!float 2e+06
  policy: 'LinearPolicy'
  learning_rate: 0.02
  delta_std: 0.05
  n_delta: 8
  n_top: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"

Swimmer-v4:
  n_timesteps: !!float 5e+05
  policy: 'LinearPolicy'
  learning_rate: 0.02
  delta_std: 0.01
  n_delta: 1
  n_top: 1
  normalize: "dict(norm_obs=True, norm_reward=False)"

HalfCheetah-v4:
  n_timesteps: !!float 3e+06
  policy: 'LinearPolicy'
  learning_rate: 0.02
  delta_std: 0.03
  n_delta: 32
  n_top: 4
  normalize: "dict(norm_obs=True, norm_reward=False)"

Hopper-v4:
  n_timesteps: !!float 1e+06
  policy: 'LinearPolicy'
  learning_rate: 0.01
  delta_std: 0.025
  n_delta: 8
  n_top: 4
  normalize: "dict(norm_obs=True, norm_reward=False)"
  alive_bonus_offset: -1.0

Walker2d-v4:
  n_timesteps: !!float 2e+06
  policy: 'LinearPolicy'
  learning_rate: 0.03
  delta_std: 0.025
  n_delta: 40
  n_top: 30
  normalize: "dict(norm_obs=True, norm_reward=False)"
  alive_bonus_offset: -1.0

Ant-v4:
  n_timesteps: !!float 1e+07
  policy: 'LinearPolicy'
  learning_rate: 0.015
  delta_std: 0.025
  n_delta: 60
  n_top: 20
  normalize: "dict(norm_obs=True, norm_reward=False)"
  alive_bonus_offset: -1.0

Humanoid-v4:
  n_timesteps: !!float 1e+07
  policy: 'LinearPolicy'
  learning_rate: 0.02
  delta_std: 0.0075
  n_delta: 230
  n_top: 230
  normalize: "dict(norm_obs=True, norm_reward=False)"
  alive_bonus_offset: -5.0

ALE/Atlantis-v5:
  n_timesteps: !!float 2e+07
  policy: 'LinearPolicy'
  learning_rate: 0.02
  delta_std: 0.05
  n_delta: 8
  n_top: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

ALE/BeamRider-v5:
  n_timesteps: !!float 2e+07
  policy: 'LinearPolicy'
  learning_rate: 0.02
  delta_std: 0.05
  n_delta: 8
  n_top: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

ALE/Boxing-v5:
  n_timesteps: !!float 2e+07
  policy: 'LinearPolicy'
  learning_rate: 0.02
  delta_std: 0.05
  n_delta: 8
  n_top: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

ALE/CrazyClimber-v5:
  n_timesteps: !!float 2e+07
  policy: 'LinearPolicy'
  learning_rate: 0.02
  delta_std: 0.05
  n_delta: 8
  n_top: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

ALE/Enduro-v5:
  n_timesteps: !!float 2e+07
  policy: 'LinearPolicy'
  learning_rate: 0.02
  delta_std: 0.05
  n_delta: 8
  n_top: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

ALE/Pong-v5:
  n_timesteps: !!float 2e+07
  policy: 'LinearPolicy'
  learning_rate: 0.02
  delta_std: 0.05
  n_delta: 8
  n_top: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

ALE/Qbert-v5:
  n_timesteps: !!float 2e+07
  policy: 'LinearPolicy'
  learning_rate: 0.02
  delta_std: 0.05
  n_delta: 8
  n_top: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

ALE/Seaquest-v5:
  n_timesteps: !!float 2e+07
  policy: 'LinearPolicy'
  learning_rate: 0.02
  delta_std: 0.05
  n_delta: 8
  n_top: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

ALE/SpaceInvaders-v5:
  n_timesteps: !!float 2e+07
  policy: 'LinearPolicy'
  learning_rate: 0.02
  delta_std: 0.05
  n_delta: 8
  n_top: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper
