# rl-baselines3-zoo hyperparameters for PPO on the MR-brake envs (keyed by the registered ids).
#
#   python -m rl_zoo3.train --algo ppo --env MRBrakeRig-v0 --gym-packages mrb_gym \
#       --conf-file configs/zoo/ppo.yml --seed 1
#   python evaluate.py --preset rig --policy logs/ppo/MRBrakeRig-v0_1/MRBrakeRig-v0.zip
#
# PPO's Gaussian acts on [-1, 1] through gymnasium's RescaleAction onto the env's Box(0, 8 A), as the
# zoo advises for PPO and as train.py does: its mean starts mid-range (4 A).  On the raw ampere box
# the mean starts at the 0 A edge, half the samples clip there, and in a 200k-step run it never left
# 0 A (docs/clients.md).  evaluate.py and agents.export read the wrapper from the run's config.yml.
# Times: dt = 0.01 s, a paper test lasts 20 s = 2000 steps.  The values mirror configs/ppo.toml (the
# default from-scratch training, docs/training.md: reward shaping, return clip, rollout size, gSDE); measured
# figures in docs/clients.md.

MRBrakeRig-v0: &rig
  # VecNormalize on observations and returns (the zoo saves the statistics to
  # <run>/MRBrakeRig-v0/vecnormalize.pkl; evaluate.py finds them there); returns clipped at ±100, not
  # SB3's ±10, so a stall's charge (hundreds of rad of IAE) is not cut off
  normalize: {norm_obs: true, norm_reward: true, clip_obs: 10.0, clip_reward: 100.0}
  # the env's reward (minus the charged IAE) plus potential-based shaping Φ = −(e²/(2a) + τ_h|e|),
  # a = 12 rad/s², τ_h = 0.5 s: it ranks policies as the IAE does, takes the braking's large predictable
  # returns out of the advantages and pays a step that shrinks a hold error at once, so the hold, where
  # the PID is beaten, is not drowned out (docs/training.md, rounds 1 and 7)
  env_kwargs:
    reward: {shaping_decel: 12.0, shaping_gamma: 1.0, shaping_hold: 0.5}
  n_envs: 16                   # parallel DummyVecEnv copies; 16 x n_steps samples per update
  n_timesteps: !!float 1.2e6   # env steps, as configs/ppo.toml
  policy: MlpPolicy
  env_wrapper:                 # the network acts in [-1, 1]; i = 4 A (a + 1) on the 0-8 A box
    - gymnasium.wrappers.RescaleAction:
        min_action: -1.0
        max_action: 1.0
  n_steps: 256                 # steps per env per rollout: 16 x 256 = 4096 samples = 2 episodes' worth
  batch_size: 1024             # minibatch (4 minibatches per epoch), as configs/ppo.toml: 255.10 rad against 512's 255.90
  n_epochs: 10                 # passes over each rollout
  gamma: 0.995                 # horizon ~ 1/(1 - gamma) = 200 steps = 2 s: the braking lasts 4-11 s
  gae_lambda: 0.95             # GAE bias/variance trade-off
  learning_rate: lin_3e-4      # Adam step, linear from 3e-4 to 0 over the run (late updates refine the hold)
  clip_range: 0.2              # PPO ratio clip
  ent_coef: 0.0                # no entropy bonus: the optimum is near bang-bang, exploration is the std
  vf_coef: 0.5                 # value-loss weight
  max_grad_norm: 0.5           # gradient clip
  # gSDE exploration, as train.py: state-dependent noise drawn afresh every 64 steps (0.64 s, longer
  # than the actuator's 0.24 s from command to torque). With SB3's independent Gaussian noise every
  # 10 ms the policies let go of full braking tens of rad/s above the target (docs/training.md).
  use_sde: true
  sde_sample_freq: 64          # 0.64 s, as train.py: with 32 the seed-1 run held above the 300 rpm targets (docs/clients.md)
  # log_std_init = -2.25: the noise weights' log std; an action std of ~0.37 in [-1, 1] (1.5 A) at
  # the start; separate 64-64 tanh actor and critic (SB3 default), which agents.export writes to the
  # torch-free format (the deterministic action is the mean, as without gSDE)
  policy_kwargs: "dict(log_std_init=-2.25, net_arch=dict(pi=[64, 64], vf=[64, 64]))"

MRBrake-v0:                    # the paper preset: near-ideal actuator, ideal sensors
  <<: *rig

MRBrakeRandomized-v0:          # rig preset, random tests (5-20 kg) and domain randomization: the
  <<: *rig                     # distribution train.py uses; harder, so a longer run
  n_timesteps: !!float 2e6     # env steps

MRBrakeRoad-v0:                # the road task: configs/ppo_road.toml's values up to session 16 (64 envs; the road
                               # config now runs 128, not measured through the zoo: docs/clients.md)
  # python -m rl_zoo3.train --algo ppo --env MRBrakeRoad-v0 --gym-packages mrb_gym --conf-file configs/zoo/ppo.yml
  # python evaluate.py --suite road --policy logs/ppo/MRBrakeRoad-v0_1/MRBrakeRoad-v0.zip
  normalize: {norm_obs: true, norm_reward: true, clip_obs: 10.0, clip_reward: 10.0}
  n_envs: 64                   # parallel stops: 64 x 128 = 8192 samples per update
  n_timesteps: !!float 1e7     # env steps (train.py's road run reaches 10-14 M in its 14-minute budget)
  policy: MlpPolicy
  frame_stack: 4               # the last 4 observations: how slip and deceleration answer the current
  env_wrapper:
    - gymnasium.wrappers.TimeLimit:  # training stops cut at 5 s (truncated, value bootstrapped): the
        max_episode_steps: 500       # starts, where short stops are won, get their share of samples
    - gymnasium.wrappers.RescaleAction:  # the network acts in [-1, 1] onto the brake's 0..i_max A
        min_action: -1.0
        max_action: 1.0
  n_steps: 128
  batch_size: 1024
  n_epochs: 5
  gamma: 0.99                  # horizon ~1 s: slip cycles and the actuator lag (tens of ms) sit well inside
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(log_std_init=-0.5, net_arch=dict(pi=[64, 64], vf=[64, 64]))"  # std ~0.6 of [-1, 1]
