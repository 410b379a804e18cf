# sb3-es: sep-CMA-ES hyperparameters for rl-zoo3 (zoo key "sep_cma_es").
# Mirrors the appendix of Wong, de Nobel, Bäck, Plaat, Kononova, "Solving Deep Reinforcement Learning Tasks
# with Evolution Strategies and Linear Policy Networks", arXiv:2402.06912 (2024): budgets from Table "stats" and
# the "Experimental Setup" section, sigma0 and lambda from Table "hyper" (lambda_def = min(128, max(32, n/2)),
# lambda_cma = 4 + 3 ln n; the values below are the ones the paper's runs used, listed with the weight
# counts n of Table "weights" in docs/zoo.md). All ES runs normalize observations with running statistics
# (VecNormalize, obs only), start at m0 = 0 and use the linear policy without bias. The three ES share the
# same settings.
# Restarts (beyond the paper, off in every entry below): add `restart_regime: 'ipop'` (or 'bipop') and
# optionally `restart_kwargs: {restart_from: 'best', stagnation_generations: 30}` to an entry, or pass
# -params restart_regime:"'ipop'" on the command line (`restarts`, its former name, still works, deprecated);
# see docs/restarts.md.

# Any env without an entry of its own (rl-zoo3 falls back to "default"): observation normalization on,
# sigma0 0.1 (the paper's value for its classic-control, Box2D and Swimmer tasks; it used 0.05 for the other
# MuJoCo tasks, 0.01 for Humanoid), population_size 'default' = 4 + floor(3 ln n) for n policy weights,
# n_envs 4 (no larger than any default population, so no VecEnv slot idles)
default:
  n_timesteps: !!float 1000000.0
  policy: 'LinearPolicy'
  sigma0: 0.1
  population_size: 'default'
  n_envs: 4
  normalize: "dict(norm_obs=True, norm_reward=False)"

# Any Atari game without an entry of its own (rl-zoo3 takes "atari" for them): the paper's Atari setting,
# as for the nine games below
atari:
  n_timesteps: !!float 20000000.0
  policy: 'LinearPolicy'
  sigma0: 1.0
  population_size: 128
  n_envs: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  # ALE v5 ends an episode itself after 108000 frames (27000 steps at frameskip 4) but has no TimeLimit:
  # the same bound, stated, so that sb3-es does not warn about an unbounded env
  max_episode_steps: 27000
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

# Classic control. Table stats: 5e5 steps; Table hyper: sigma0 0.1, lambda 4; 4 x 2 = 8 weights
CartPole-v1:
  n_timesteps: !!float 500000.0
  policy: 'LinearPolicy'
  sigma0: 0.1
  population_size: 4
  n_envs: 4
  normalize: "dict(norm_obs=True, norm_reward=False)"

# Table stats: 5e5; Table hyper: sigma0 0.05, lambda 4; 6 x 3 = 18 weights
Acrobot-v1:
  n_timesteps: !!float 500000.0
  policy: 'LinearPolicy'
  sigma0: 0.05
  population_size: 4
  n_envs: 4
  normalize: "dict(norm_obs=True, norm_reward=False)"

# Table stats: 5e5; Table hyper: sigma0 0.1, lambda_def = 32; 3 x 1 = 3 weights
Pendulum-v1:
  n_timesteps: !!float 500000.0
  policy: 'LinearPolicy'
  sigma0: 0.1
  population_size: 32
  n_envs: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"

# Box2D. The paper's LunarLander-v2 no longer exists in gymnasium 1.x; v3 has the same dynamics
# and reward with bug fixes. Table stats: 5e5; Table hyper: sigma0 0.1, lambda_def = 32; 8 x 4 = 32 weights
LunarLander-v3:
  n_timesteps: !!float 500000.0
  policy: 'LinearPolicy'
  sigma0: 0.1
  population_size: 32
  n_envs: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"

# Table stats: 2e6; Table hyper: sigma0 0.1, lambda_def = 48; 24 x 4 = 96 weights.
# Training reward clipped to [-1, 1] per step (fitness_reward_clip, fitness only): the paper's text does not state it,
# its code does; without it the -100 of a fall makes standing still the optimum (measured: -5 vs 228).
BipedalWalker-v3:
  n_timesteps: !!float 2000000.0
  policy: 'LinearPolicy'
  sigma0: 0.1
  population_size: 48
  n_envs: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  fitness_reward_clip: 1.0
  # actions clipped to the bounds instead of tanh, as the paper's code does on this task: 243 +- 15 (CSA-ES) and
  # 234 +- 17 (sep-CMA-ES) against 208 +- 69 and 155 +- 85 with tanh, 3 seeds (docs/results/NOTES.md, "Ablations")
  policy_kwargs: "dict(squash_output=False)"

# MuJoCo. Table stats: 5e5; Table hyper: sigma0 0.1, lambda 4; 8 x 2 = 16 weights
Swimmer-v4:
  n_timesteps: !!float 500000.0
  policy: 'LinearPolicy'
  sigma0: 0.1
  population_size: 4
  n_envs: 4
  normalize: "dict(norm_obs=True, norm_reward=False)"

# MuJoCo. Table stats: 5e5; Table hyper: sigma0 0.1, lambda 4; 8 x 2 = 16 weights
# (the -v5 id: same settings as the paper's -v4)
Swimmer-v5:
  n_timesteps: !!float 500000.0
  policy: 'LinearPolicy'
  sigma0: 0.1
  population_size: 4
  n_envs: 4
  normalize: "dict(norm_obs=True, norm_reward=False)"

# Table stats: 1e6; Table hyper: sigma0 0.05, lambda_def = 32; 11 x 3 = 33 weights;
# healthy bonus (1 per step) removed from the training fitness, as in ARS (Mania et al. 2018)
Hopper-v4:
  n_timesteps: !!float 1000000.0
  policy: 'LinearPolicy'
  sigma0: 0.05
  population_size: 32
  n_envs: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  alive_bonus_offset: -1.0

# Table stats: 1e6; Table hyper: sigma0 0.05, lambda_def = 32; 11 x 3 = 33 weights;
# healthy bonus (1 per step) removed from the training fitness, as in ARS (Mania et al. 2018)
# (the -v5 id: same settings as the paper's -v4)
Hopper-v5:
  n_timesteps: !!float 1000000.0
  policy: 'LinearPolicy'
  sigma0: 0.05
  population_size: 32
  n_envs: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  alive_bonus_offset: -1.0

# Table stats: 3e6; Table hyper: sigma0 0.05, lambda_cma (4 + floor(3 ln 102) = 17; the runs used 18); 17 x 6 = 102 weights
HalfCheetah-v4:
  n_timesteps: !!float 3000000.0
  policy: 'LinearPolicy'
  sigma0: 0.05
  population_size: 18
  n_envs: 6
  normalize: "dict(norm_obs=True, norm_reward=False)"

# Table stats: 3e6; Table hyper: sigma0 0.05, lambda_cma (4 + floor(3 ln 102) = 17; the runs used 18); 17 x 6 = 102 weights
# (the -v5 id: same settings as the paper's -v4)
HalfCheetah-v5:
  n_timesteps: !!float 3000000.0
  policy: 'LinearPolicy'
  sigma0: 0.05
  population_size: 18
  n_envs: 6
  normalize: "dict(norm_obs=True, norm_reward=False)"

# Table stats: 2e6; Table hyper: sigma0 0.05, lambda_def (102/2 = 51; the runs used 52); 102 weights; healthy bonus 1 removed
Walker2d-v4:
  n_timesteps: !!float 2000000.0
  policy: 'LinearPolicy'
  sigma0: 0.05
  population_size: 52
  n_envs: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  alive_bonus_offset: -1.0

# Table stats: 2e6; Table hyper: sigma0 0.05, lambda_def (102/2 = 51; the runs used 52); 102 weights; healthy bonus 1 removed
# (the -v5 id: same settings as the paper's -v4)
Walker2d-v5:
  n_timesteps: !!float 2000000.0
  policy: 'LinearPolicy'
  sigma0: 0.05
  population_size: 52
  n_envs: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  alive_bonus_offset: -1.0

# Table stats: 1e7; Table hyper: sigma0 0.05, lambda_def = 108; 27 x 8 = 216 weights; healthy bonus 1 removed
Ant-v4:
  n_timesteps: !!float 10000000.0
  policy: 'LinearPolicy'
  sigma0: 0.05
  population_size: 108
  n_envs: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  alive_bonus_offset: -1.0

# Table stats: 1e7; Table hyper: sigma0 0.05, lambda_def = 108; 27 x 8 = 216 weights; healthy bonus 1 removed
# (the -v5 id: same settings as the paper's -v4)
Ant-v5:
  n_timesteps: !!float 10000000.0
  policy: 'LinearPolicy'
  sigma0: 0.05
  population_size: 108
  n_envs: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  alive_bonus_offset: -1.0

# Table stats: 1e7; Table hyper: sigma0 0.01, lambda_def = 128; 376 x 17 = 6392 weights; healthy bonus 5 removed
Humanoid-v4:
  n_timesteps: !!float 10000000.0
  policy: 'LinearPolicy'
  sigma0: 0.01
  population_size: 128
  n_envs: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  alive_bonus_offset: -5.0

# Table stats: 1e7; Table hyper: sigma0 0.01, lambda_def = 128; 376 x 17 = 6392 weights; healthy bonus 5 removed
# (the -v5 id: same settings as the paper's -v4)
Humanoid-v5:
  n_timesteps: !!float 10000000.0
  policy: 'LinearPolicy'
  sigma0: 0.01
  population_size: 128
  n_envs: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  alive_bonus_offset: -5.0

# Atari from RAM (Table atari). 128 RAM bytes scaled to [-1, 1], frameskip 4, no sticky actions;
# sigma0 1.0, lambda_def = 128 (n = 128 x n_actions >= 512). The paper trained for 20,000 episodes;
# as a step budget we use the 2e7 steps it gave DQN
ALE/Atlantis-v5:
  n_timesteps: !!float 20000000.0
  policy: 'LinearPolicy'
  sigma0: 1.0
  population_size: 128
  n_envs: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  max_episode_steps: 27000
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

# Atari from RAM (Table atari). 128 RAM bytes scaled to [-1, 1], frameskip 4, no sticky actions;
# sigma0 1.0, lambda_def = 128 (n = 128 x n_actions >= 512). The paper trained for 20,000 episodes;
# as a step budget we use the 2e7 steps it gave DQN
ALE/BeamRider-v5:
  n_timesteps: !!float 20000000.0
  policy: 'LinearPolicy'
  sigma0: 1.0
  population_size: 128
  n_envs: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  max_episode_steps: 27000
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

# Atari from RAM (Table atari). 128 RAM bytes scaled to [-1, 1], frameskip 4, no sticky actions;
# sigma0 1.0, lambda_def = 128 (n = 128 x n_actions >= 512). The paper trained for 20,000 episodes;
# as a step budget we use the 2e7 steps it gave DQN
ALE/Boxing-v5:
  n_timesteps: !!float 20000000.0
  policy: 'LinearPolicy'
  sigma0: 1.0
  population_size: 128
  n_envs: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  max_episode_steps: 27000
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

# Atari from RAM (Table atari). 128 RAM bytes scaled to [-1, 1], frameskip 4, no sticky actions;
# sigma0 1.0, lambda_def = 128 (n = 128 x n_actions >= 512). The paper trained for 20,000 episodes;
# as a step budget we use the 2e7 steps it gave DQN
ALE/CrazyClimber-v5:
  n_timesteps: !!float 20000000.0
  policy: 'LinearPolicy'
  sigma0: 1.0
  population_size: 128
  n_envs: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  max_episode_steps: 27000
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

# Atari from RAM (Table atari). 128 RAM bytes scaled to [-1, 1], frameskip 4, no sticky actions;
# sigma0 1.0, lambda_def = 128 (n = 128 x n_actions >= 512). The paper trained for 20,000 episodes;
# as a step budget we use the 2e7 steps it gave DQN
ALE/Enduro-v5:
  n_timesteps: !!float 20000000.0
  policy: 'LinearPolicy'
  sigma0: 1.0
  population_size: 128
  n_envs: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  max_episode_steps: 27000
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

# Atari from RAM (Table atari). 128 RAM bytes scaled to [-1, 1], frameskip 4, no sticky actions;
# sigma0 1.0, lambda_def = 128 (n = 128 x n_actions >= 512). The paper trained for 20,000 episodes;
# as a step budget we use the 2e7 steps it gave DQN
ALE/Pong-v5:
  n_timesteps: !!float 20000000.0
  policy: 'LinearPolicy'
  sigma0: 1.0
  population_size: 128
  n_envs: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  max_episode_steps: 27000
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

# Atari from RAM (Table atari). 128 RAM bytes scaled to [-1, 1], frameskip 4, no sticky actions;
# sigma0 1.0, lambda_def = 128 (n = 128 x n_actions >= 512). The paper trained for 20,000 episodes;
# as a step budget we use the 2e7 steps it gave DQN
ALE/Qbert-v5:
  n_timesteps: !!float 20000000.0
  policy: 'LinearPolicy'
  sigma0: 1.0
  population_size: 128
  n_envs: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  max_episode_steps: 27000
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

# Atari from RAM (Table atari). 128 RAM bytes scaled to [-1, 1], frameskip 4, no sticky actions;
# sigma0 1.0, lambda_def = 128 (n = 128 x n_actions >= 512). The paper trained for 20,000 episodes;
# as a step budget we use the 2e7 steps it gave DQN
ALE/Seaquest-v5:
  n_timesteps: !!float 20000000.0
  policy: 'LinearPolicy'
  sigma0: 1.0
  population_size: 128
  n_envs: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  max_episode_steps: 27000
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper

# Atari from RAM (Table atari). 128 RAM bytes scaled to [-1, 1], frameskip 4, no sticky actions;
# sigma0 1.0, lambda_def = 128 (n = 128 x n_actions >= 512). The paper trained for 20,000 episodes;
# as a step budget we use the 2e7 steps it gave DQN
ALE/SpaceInvaders-v5:
  n_timesteps: !!float 20000000.0
  policy: 'LinearPolicy'
  sigma0: 1.0
  population_size: 128
  n_envs: 8
  normalize: "dict(norm_obs=True, norm_reward=False)"
  max_episode_steps: 27000
  env_kwargs:
    obs_type: 'ram'
    frameskip: 4
    repeat_action_probability: 0.0
  env_wrapper: sb3_es.wrappers.RamScaleWrapper
