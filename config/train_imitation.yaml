# Training settings of checkpoints/macpo_imitation.pt: `v2g train --config config/train_imitation.yaml`. The
# settings of config/train_deadline.yaml (MACPO on the day distribution, scale-free observation, corrections
# to the deadline-aware flat-load rule on the feasible interval), with MACPO starting from policies fitted to
# MPC by DAgger (the imitation keys at the end; v2g_ros/rl/imitation.py). Keys are validated by
# v2g_ros/rl/config.py; docs/training.md explains every choice.

algo: macpo             # macpo | ppo (BL5)
seed: 0                 # network init, exploration noise, update order; training days use seeds
                        # day_seed_offset * (seed + 1) + episode (evaluation seeds below the offset stay unseen)
# The 200-episode run's states (every ~30 s, checkpoint_every_s) were scored on the 30 validation days and the
# one at episode 97 ships (docs/training.md, which says how exactly a rerun reproduces it).
episodes: 97
# 20 days of the distribution per update (one EV population per episode): with 10 days and max_kl 0.01
# (train_flat.yaml's settings) the corrections walked away from the rule (screened without its horizon
# part: median G on the validation days 0.907 after 1 episode, 0.82 after 392-815; docs/training.md)
n_parallel_days: 20
scenario_config: null   # null: config/scenario_default.yaml
# What the agents observe (v2g_ros/core/observation.py): paper = the 28 raw numbers of Sec. III-A,
# scale_free = dimensionless (powers over the transformer limit, prices within the day's tariff,
# day-ahead forecasts, the EVA's feasible interval); docs/training.md.
observation: scale_free
# Training days: scenario = the scenario's day with sessions sampled per day (the paper's setting);
# distribution = days of the day distribution's train split (v2g_ros/core/day_distribution.py);
# user = the train split (by date) of the user's own multi-day data (docs/days.md), the two files below.
days: distribution
days_config: null       # null: config/days_default.yaml
user_sessions_csv: null
user_profiles_csv: null
# Where an action a in [-1, 1] lands (v2g_ros/core/env.py): sop = eq. (7)'s SOP limits of the plugged
# EVs (the paper); feasible = the safety layer's interval (SOP, envelopes, eqs. 5 and 7), so every
# action keeps the constraints but eq. (6) and the agent learns where inside them to be.
action_range: feasible
# What an action of 0 means (v2g_ros/core/observation.py): none = the action itself (the paper); flat_load =
# a correction to the flat-load rule; deadline_flat = a correction to that rule leaning with the tariff and
# meeting the EVs' departures (both need observation: scale_free), so an untrained policy acts as the rule.
action_reference: deadline_flat
# Training reward scale: fixed = the scenario's reward.scale; zero_day = each day's own cost of doing
# nothing, so days of any size weigh alike and doing nothing returns -1 (docs/training.md).
reward_normalization: zero_day

# Networks (paper Sec. III-A: fully connected, ReLU; sizes not given). 64x64 is the MAPPO/HATRPO
# MPE default width (Yu et al. 2022; Kuba et al. 2022), ample for 28 inputs and one action.
hidden_sizes: [64, 64]
# Initial exploration std exp(-1.5) = 0.22 of the half action range: the policy starts at the rule
# (its mean is ~0) and explores corrections around it, not the whole interval (-0.5 in train_default.yaml).
log_std_init: -1.5
# Floor of the learnable log std: exp(-3) = 0.05 of the half action range (about 25 kW per EVA at
# night). Without it the trust-region steps drove the std from 0.61 to 0.02 in 500 episodes and to
# 0.005 by 3500 (the shipped 2026-12-12 run), after which the mean could move only ~0.002 per update
# and training stalled (docs/training.md, "Diagnosis"). Evaluation uses the mean action, so the floor
# only keeps the training samples informative; null disables it. MACPO's policies only (BL5 below).
min_log_std: -3.0
obs_clip: 10.0          # normalised inputs clipped to +-10 std (SB3 VecNormalize default)

gamma: 0.99             # paper Sec. IV-B
gae_lambda: 0.95        # paper Sec. IV-B
# End of the day: false = V(s_K) = 0 (the day is the whole finite-horizon task); true = time-limit
# bootstrap with V(s_K), which let the critics diverge in our runs (docs/training.md, buffer.py).
bootstrap_final_value: false

# CPO (paper Sec. IV-B: cost limit 0.1; CG and line search 10 iterations, "step size 0.1").
cost_limit: 0.1         # d, on the per-step average cost J_C (fraction of steps with a violation)
# delta, the KL radius. The paper gives no delta ("step size 0.1" is ambiguous); 0.01 is the TRPO /
# HATRPO / OmniSafe CPO default (Schulman et al. 2015: 0.01). 0.1 (the other reading) moved each agent
# by KL ~0.07 per 100-sample update: held-out DSO cost 491 after 3500 episodes, 366 with 0.01 after
# 700 (docs/training.md, "Tuning runs"). Here 0.001: the rule is already close to the optimum, so each
# update may move the corrections only a little (docs/training.md, "The checkpoint that corrects the
# deadline-aware rule").
max_kl: 0.001
cg_iterations: 10       # paper
cg_damping: 0.1         # Fisher damping of the TRPO/HATRPO reference codes (Schulman et al. 2015 use 0.1)
line_search_steps: 10   # paper
line_search_backtrack: 0.8  # step fraction per backtrack (OmniSafe CPO default 0.8; 0.8^9 = 0.13)

# Critics (paper: Adam, lr 5e-4, "several epochs"). 20 full-batch epochs on each 100-sample episode:
# with HATRPO's default of 5 the reward critic explained only 30-60 % of the within-slot variance of
# the returns (the part the advantages need), with 20 it explains 60-90 %, and the held-out DSO cost
# after 700 episodes fell from 366 to 338 (docs/training.md, "Tuning runs").
critic_lr: 5.0e-4
critic_epochs: 20
# The reward critic regresses on returns normalised by their running mean / std over all batches so far
# and is read denormalised (MAPPO's value normalisation, Yu et al. 2022). The day's training reward rises
# from ~-3.3 to ~-0.34 over the run while the within-slot return spread (the advantages) is ~0.03, so the raw
# targets kept drifting in scale. Screened at 1000 episodes on 20 held-out days: DSO cost 305.8 vs 340.5
# with raw returns; the full 3500-episode run: 280.8 vs 285.4 on 100 held-out days (docs/training.md,
# "Speed and tuning"). MACPO only (BL5 stays as shipped).
value_normalization: true

# BL5 PPO (Schulman et al. 2017 / CleanRL continuous defaults: lr 3e-4, clip 0.2, 10 epochs,
# grad-norm 0.5; 4 minibatches of the 100-sample episode batch).
ppo_lr: 3.0e-4
ppo_epochs: 10
ppo_clip: 0.2
ppo_minibatches: 4
ppo_max_grad_norm: 0.5
# Early stop of the PPO epochs once the mean approximate KL exceeds 1.5 x target (Spinning Up PPO,
# target_kl 0.01): without it the 40 minibatch steps per episode moved the policy by KL ~0.2 per
# update and training oscillated (first BL5 run, docs/training.md).
ppo_target_kl: 0.01
# BL5's std floor: none (null), so `v2g train --algo ppo --seed 0 --episodes 2000` still reproduces the
# shipped BL5. Measured on 100 held-out days (docs/training.md): BL5 without a floor scores DSO cost
# 337.3 after 2000 episodes and 359.7 after 3500 (it degrades); with MACPO's floor (-3) 339.6 after 3500.
ppo_min_log_std: null

# Wall time in seconds between resumable training states (training_state.pt, written atomically after the
# episode in which the interval ran out, and after the last episode): ~33 episodes apart here (0.9 s each),
# the states the validation days scored. One is also written right after the imitation (episode 0).
checkpoint_every_s: 30
day_seed_offset: 1000000

# DAgger (v2g_ros/rl/imitation.py): round 0 labels 100 days MPC runs itself, rounds 1-2 the days the policies
# fitted so far run (~10 min of MPC solves a round on 2 workers, 30 min for the three); each round refits one
# network to all labels so far. On the validation days the imitation alone had median G 0.948 (the rule 0.926).
imitation_rounds: 3
imitation_days: 100
imitation_epochs: 1000
imitation_lr: 1.0e-3
