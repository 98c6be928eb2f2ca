# rl-baselines3-zoo hyperparameters for SAC on the MR-brake envs (keyed by the registered ids).
#
#   python -m rl_zoo3.train --algo sac --env MRBrakeRig-v0 --gym-packages mrb_gym \
#       --conf-file configs/zoo/sac.yml --seed 1
#   python evaluate.py --preset rig --policy logs/sac/MRBrakeRig-v0_1/MRBrakeRig-v0.zip
#
# SAC's actor is tanh-squashed and SB3 rescales it onto the env's Box(0, 8 A) (evaluate.py and
# agents.export apply the same map).  Times: dt = 0.01 s, a paper test is 2000 steps.  SAC does not
# beat the PID with these values yet; it comes within 1 % (figures in docs/clients.md).

MRBrakeRig-v0: &rig
  normalize: true              # VecNormalize on observations and returns; statistics saved to
                               # <run>/MRBrakeRig-v0/vecnormalize.pkl (evaluate.py finds them there)
  n_envs: 1                    # one env: SAC's cost is the gradient steps, not the env
  n_timesteps: !!float 1.5e5   # env steps (75 episodes); with train_freq 2: 70k gradient steps, ~11 min
                               # of one core (~12 ms of CPU per gradient step here, docs/clients.md)
  # the env's reward plus train.py's potential-based shaping (docs/training.md): 329 rad of paper-test
  # IAE against 540 without it (docs/clients.md), still far from the PID's 258
  env_kwargs:
    reward: {shaping_decel: 12.0, shaping_gamma: 1.0, shaping_hold: 0.5}
  policy: MlpPolicy
  learning_rate: !!float 3e-4  # Adam step for actor, critics and the entropy coefficient
  buffer_size: 300000          # replay buffer, transitions: holds the whole run
  learning_starts: 10000       # random-action steps before the first update (5 episodes)
  batch_size: 256              # transitions per gradient step
  tau: 0.005                   # Polyak averaging of the target critics
  gamma: 0.995                 # horizon ~ 200 steps = 2 s against a 4-11 s braking
  train_freq: 2                # env steps between updates: the gradient steps are the cost, not the env
  gradient_steps: 1            # gradient steps per update
  ent_coef: auto               # learned entropy coefficient, tuned to reach target_entropy
  # a narrower policy than SB3's default target (-1 for the 1-D action): with -1 SAC held 1.7 rad/s below
  # the target (paper-test IAE 329 rad); with -3, 260 (best_model) against the PID's 258 (docs/clients.md)
  target_entropy: -3.0
  use_sde: false               # plain Gaussian + tanh; gSDE (exported since session 8) scored no better (docs/clients.md)
  # 2 x 64 ReLU actor and critics: a 1-D action from 8 observations; SB3's default 2 x 256 costs
  # ~1.6x the CPU per gradient step here for no need shown yet.  agents.export writes the actor
  policy_kwargs: "dict(net_arch=[64, 64])"

MRBrake-v0:                    # the paper preset: near-ideal actuator, ideal sensors
  <<: *rig

MRBrakeRandomized-v0:          # rig preset, random tests (5-20 kg) and domain randomization
  <<: *rig
  n_timesteps: !!float 2e5     # env steps
