# herdflow parameters: one section per stage (docs/method.md). Values marked "ours" are
# not from the paper; everything else is the paper's (or the authors' simulator's).

world:
  px_per_m: 5              # paper: images and thresholds at 5 px per metre
  size: [50.0, 50.0]       # paper: 50 m x 50 m world, walls on the border

sim:                       # the sheep are the authors' simulator's (jmlien/shepherding), coefficients the paper's
  dt: 0.05                 # seconds per simulation step (authors' simulator)
  view_range: 6.0          # r_v, metres (paper's 30 px "sensor range"); the obstacle ray is r_v - body_radius long
  body_radius: 0.43        # authors' simulator: sheep are discs of 0.43 m (contact with sheep, obstacles, walls)
  fear_range: 6.0          # r_f, metres (authors: the view radius)
  max_force: 30.0          # newtons: the budget, fear first, then damping, obstacle, separation, alignment, cohesion
  mass: 5.0                # kg
  max_speed: 2.5           # m/s (authors' simulator, hard-coded)
  damping: 1.0             # D
  noise_std: 0.0           # std of a Gaussian behaviour-noise force, newtons (authors' simulator: none; > 0 switches it on)
  restitution: 0.1         # authors' simulator
  shepherd_mass: 0.2       # kg
  shepherd_damping: 1.0
  shepherd_max_speed: 15.0 # ours, calibrated: the authors' simulator has no cap and its rule shepherds reach
                           # ~15 m/s (15 N pull vs damping 1); at 4 m/s the simple rule out-herded the complex one
  contact_offset: 0.0001   # ours: metres outside an edge a colliding point is put
  min_heading_speed: 0.001 # ours: below this speed a sheep has no heading (and casts no obstacle ray)
  contact_separation: 5.0  # authors' simulator: touching sheep push apart with max(5, S)
  alignment_min_speed: 0.1 # authors' simulator: sheep align only when |v_i| |v_j| > 0.1^2 (m/s)^2
  spawn_speed: 1.0         # authors' simulator: every sheep starts at 1 m/s in a random direction
  default_max_steps: 6000  # paper: 1000-6000 steps on predefined maps

behaviour:                 # paper: fixed coefficients on predefined maps
  separation: 1.0
  alignment: 10.0
  cohesion: 5.0
  obstacle: 10.0           # authors' simulator
  fear: 10.0

scenarios:
  seed: 2024               # ours: seed of every perturbed map
  lattice_goals: [1, 2, 3, 4, 5]   # paper: five goal areas
  pachinko_goals: [1, 2, 3]        # paper: several goal areas; 1-5 exist (1 = the authors' goal), we write three to keep the laptop run short (dvc.yaml's field stage and eval.pachinko use these)
  three_layer_gaps: [0, 1, 2, 3]   # paper: variants with 0-3 gaps
  perturbed_per_variant: 4 # ours: perturbed samples written per gap variant (contact sheet)
  perturbation:
    location_m: 0.5        # paper: fence location noise <= 2.5 px
    orientation_deg: 8.0   # paper: fence orientation noise <= 8 degrees
    short_fence_flip: 0.25 # ours: chance that a short fence appears/vanishes
    location_std_m: 0.25   # ours: std of each location-noise component before clipping to location_m
    orientation_std_deg: 4.0 # ours: std of the orientation noise before clipping to orientation_deg
  max_steps:
    lattice: 6000          # paper: 1000-6000
    pachinko: 6000         # paper: 1000-6000
    three_layer: 11000     # paper: 11000 for perturbed maps with 7-8 sheep
  geometry:                # sizes shared by the layouts (obstacle shapes: the paper's Figs. 3-4)
    start_radius_m: 3.0    # ours: sheep spawn disc radius
    goal_radius_m: 5.0     # ours: goal circle radius
    fence_thickness_m: 1.5 # ours, from the paper's Fig. 4: three-layer fences ~1.5 m thick
    wall_overlap_m: 1.0    # ours: wall-side fence ends reach this far past the wall (then clipped), so noise never opens a crack
    disc_clearance_m: 0.5  # ours: perturbed start/goal discs keep this far from every fence

field:                     # the potential-field surrogate, stage `field` (docs/method.md)
  potential:               # distances in grid cells, as the paper's wavefront counts them
    alpha: 1.0             # paper: fixed to 1 (a linear factor)
    beta: 0.5              # ours: `field show` default only; the stage searches beta
    gamma: 0.0             # ours: `field show` default only; the stage searches gamma
    delta: 0.0             # ours: `field show` default only; the stage searches delta
    cell: 0.5              # paper: grid cell 2.5 px = 0.5 m
    grad_radius: 1.0       # ours: circle searched for the lowest cell, metres (2 cells)
    force_scale: 0.05      # ours: newtons per unit of potential drop (paper: "proportional")
    max_force: 10.0        # ours: field force clip, newtons = the fear coefficient it stands in for
  optimize:
    runs: 10               # ours: laptop default; the paper's scale is 100 runs per value
    n_sheep: 7             # paper: 7 sheep
    seed: 0                # ours: first episode seed (the same seeds for every tried value)
    beta_grid: [0.0, 1.0, 0.05]    # paper: beta from 0 to 1, step 0.05 (start, stop, step)
    gamma_grid: [1.0, 100.0, 5.0]  # paper: gamma from 1 to 100, step 5
    delta_grid: [0.0, 1.0, 0.2]    # paper: delta from 0 to 1, step 0.2 (>= 1/d_obst_max)
    weight_time: 1.0       # ours: objective weight of completion time / max_steps
    weight_radius: 1.0     # ours: objective weight of max group radius / radius_norm_m
    radius_norm_m: 8.0     # ours: radius normaliser = the paper's 40 px failure radius (failed runs and wider flocks count as it)
    max_steps: 0           # ours: 0 = each scenario's own limit
    workers: 2             # ours: processes sharing one step's values (a 2-core laptop)

shepherds:                 # the rule-based baselines of herdflow rollout (docs/method.md)
  control_interval: 1      # ours: simulation steps a command is held (1 = re-plan every step)
  pull:
    force: 15.0            # authors' simulator: command force 15 * unit(target - p)
    dead_zone: 0.5         # authors' simulator: no force within 0.5 m of the target
  roadmap:
    nodes: 80              # authors' simulator: ~80 PRM nodes (uniform / medial axis / obstacle-based thirds)
    neighbours: 5          # authors' simulator: k = 5 nearest visible neighbours
    node_clearance: 0.43   # authors' simulator: nodes are free for the shepherd's 0.43 m body (our 1.5 m made the rule ~0.15 better than theirs)
    edge_clearance: 0.43   # authors' simulator: edges are free for the shepherd's 0.43 m body
    obstacle_offset: 1.5   # ours: obstacle-based nodes lie 0-1.5 m beyond the clearance
    medial_cell: 0.5       # ours: medial axis read off a 0.5 m clearance grid (the field's cell)
    lookup_cell: 1.0       # ours: per-cell visibility lookup at 1 m (queries are gathers, not geometry)
    max_attempts: 4        # ours: resample with twice the nodes until the start reaches the goal
    seed: 0                # ours: base seed of the node sampling (mixed with the map and the episode's seed)
    per_episode: true      # authors' simulator: a fresh roadmap every run (one roadmap per map made every success rate hinge on one draw)
  simple_rule:
    milestone_distance: 5.0  # authors' simulator: M1 = first path node more than 5 m from the flock centre
    min_steer_radius: 2.0    # authors' simulator: steering distance R >= 2 m
    steer_offset: 0.0        # ours: nothing added to the enclosing radius (the paper's rule)
    link_distance: 6.0       # ours: sheep within the view range r_v that see each other form a group
    compact_factor: 2.58     # authors' simulator: a sheep farther than 6 x 0.43 m x sqrt(2n) from its n-sheep
                             # group's centre is split off (9.65 m at 7 sheep)
    waypoint_reached: 1.0    # ours: a roadmap waypoint nearer than 1 m counts as reached
    wall_clearance: 0.5      # ours: steering points beyond a wall are clamped 0.5 m inside it
  complex_rule:
    milestone_distance: 1.0  # authors' simulator: its rule with a working stop-turn ("multiple", one shepherd) aims M1 1 m out
    safe_margin: 2.5         # authors' simulator: safe circle radius R_f + 2.5 m
    tangent_lookahead: 1.0   # ours: the tangent target leads 1 m along the safe circle
    stop_turn_max_radius: 6.0  # authors' simulator: stop-turn only when R_f <= 6 m
    stop_turn_angle_deg: 45.0  # authors' simulator: flock heading more than 45 degrees off course
    stop_turn_force: 10.0      # authors' simulator: pull strength 10 while stop-turning
    min_heading_speed: 0.5     # ours, calibrated: below 0.5 m/s a drifting flock (e.g. sliding along a wall) gets no stop-turn
    wall_margin: 0.5           # ours: tangent targets within 0.5 m of a wall count as blocked
  strombom:
    agent_distance: 1.0        # ours: r_a scaled to our sheep (Strömbom's r_a = 2 in his units)
    collect_factor: 1.0        # Strömbom 2014: collect beyond f(N) = r_a * N^(2/3)
    drive_factor: 1.0          # Strömbom 2014: driving point r_a * sqrt(N) behind the flock
    collect_offset_factor: 1.0 # Strömbom 2014: collecting point r_a behind the straggler
    stop_factor: 0.0           # ours: Strömbom's "stop within 3 r_a of a sheep" off (our shepherd has inertia)

env:                       # the learning environment herdflow/Herd-v0 (docs/env.md)
  frame_skip: 5            # paper: an action is held for k = 5 simulation steps
  frame_stack: 4           # paper: four stacked frames form the state
  n_sheep: [5, 8]          # ours (paper: 5-6 on the perturbed training maps; [n, n]: a fixed count): the held-out
                           # flock of 7 is larger than any in training (and fills a slot of the state observation
                           # 5-6 sheep never fill); 0.76 [0.70, 0.81] held out over 0-3 gaps against 0.47 (one run
                           # each, docs/learning.md). The evaluated flocks stay the paper's
  render_px_per_m: 10.0    # ours: scale of the rgb_array world picture
  parallel_threshold: 64   # ours: batches this big step on threads (waking threads costs more than 16 episodes)
  action:
    directions: 8          # paper: eight directions
    force: 15.0            # ours: fixed force on the shepherd, newtons (the rule shepherds' pull strength)
    angle_noise_std_deg: 11.25  # ours: std of the Gaussian angle noise before clipping
    angle_noise_max_deg: 22.5   # paper: noise clipped to +-22.5 degrees
    stop: false            # ours: one more action with no force (the paper has none; it did not help cloning, docs/learning.md)
    waypoint_m: null       # ours: null = the paper's action (a fixed force held 5 steps, up to 3.75 m); a distance: each
                           # action is a waypoint that far away, pulled toward every step as the rules pull (docs/learning.md)
    dead_zone_m: 0.5       # ours: with waypoint_m, no pull within this of the waypoint (the rules' shepherds.pull.dead_zone)
  observation:             # the pixel scale is world.px_per_m (84 px = 16.8 m)
    size_px: 84            # paper: 84 x 84 frames
    blob_radius_m: 1.0     # ours: radius of a sheep's pixel blob (paper: the sheep's "sensor range"; tune it)
    blob_step: 20          # ours: pixel value added per sheep blob covering a pixel (the density)
    blob_max_count: 8      # ours: overlaps counted up to 8 sheep (8 x 20 = 160)
    field_search_m: 5.0    # ours: circle searched for the field line's lowest-potential point, metres
    velocity_horizon_s: 2.0  # ours: velocity line = mean velocity x 2 s, before the doubling
    line_factor: 2.0       # paper: lines doubled in length, the part inside the bounding circle cut
    lines_from_circle: true  # ours: the doubled lines start at the bounding circle (the paper cuts their inner part,
                           # which hides both lines whenever the authors' wider flock is more than 10 m across)
    shepherd_px: 3         # paper: the shepherd is 3 x 3 pixels
    goal_circle: false     # ours: also draw the goal disc's edge (the paper draws the goal as one pixel)
    kind: state            # ours (paper: frames, the stacked frames; experiments/params/frames.yaml): the flock's
                           # geometry as numbers (herdflow.env.state, docs/env.md), the learner that herds on a CPU
    nearest_sheep: 8       # ours: with kind state, the nearest sheep listed by their offsets from the shepherd
    obstacle_rays: 16      # ours: with kind state, obstacle distances along 16 directions from the shepherd
    ray_range_m: 10.0      # ours: with kind state, the longest obstacle distance reported
    values:                # ours: one value per kind, none a blob level (multiple of blob_step)
      background: 0
      field_line: 50       # paper: the field line is dark ("black")
      velocity_line: 110   # paper: the velocity line is grey
      bounding_circle: 170
      flock_center: 190    # drawn on the border only when the flock centre is out of view
      goal: 210
      obstacle: 230
      wall: 240
      shepherd: 255
  reward:
    projection_scale: 2.0  # paper: projection reward within [-2, +2] (flock mean in [-1, 1] times 2)
    no_push_penalty: -0.1  # ours: a step with every sheep outside the fear range (paper: "penalized")
    radius_penalty_m: 12.0 # ours (paper: 30 px = 6 m): the authors' flock spreads wider than the paper's sheep;
                           # the complex rule, driving this env, passes 10 m in half its successful episodes
    radius_penalty: -2.0   # ours: the paper's "big negative reward" (as large as the best push)
    radius_terminate_m: 25.0   # ours (paper: 40 px = 8 m): at 8 m the complex rule fails 70 % of the training
                               # episodes in this env; its successful ones reach at most 22 m (48 runs)
    distance_penalty_m: 20.0   # ours (paper: 60 px = 12 m): the rule chases stragglers far from the flock centre
    distance_penalty: -1.0     # ours: the paper's "negative reward"
    distance_terminate_m: 35.0 # ours (paper: 80 px = 16 m): at 16 m the rule fails 45 % of the training episodes;
                               # its successful ones stay within 32 m
    success_reward: 20.0   # paper: +20
    failure_reward: -20.0  # paper: -20 on failure or time-out
    progress_scale: 0.0    # ours, not in the paper (0: off): reward per metre the flock's mean distance to the
                           # goal along free cells shrank in the agent step; docs/learning.md measures it
  randomization:           # paper: clipped Gaussians on the perturbed training maps
    separation: [0.5, 1.5] # paper
    alignment: [8.0, 12.0] # paper
    cohesion: [3.0, 7.0]   # paper
    fear: [8.0, 12.0]      # paper
    std_fraction: 0.25     # ours: std = a quarter of the range width, mean its middle

train:                     # the learner HerdDQN (herdflow.rl, docs/method.md)
  learning_rate: 2.5e-4    # ours (paper: Adam, lr 1e-4; Mnih et al. 2015's rate): 6, 5, 4 of 16 held-out maps against
                           # 3, 1, 3 at 1e-4 (one seed each, 200 000 / 400 000 / 436 000 agent steps, docs/learning.md)
  gamma: 0.99              # paper
  buffer_size: 200000      # ours (paper: 25 000 transitions): 44 floats a transition (70 MB), so a long memory is cheap
  batch_size: 64           # ours (paper: 32): four gradient steps of 64 per vector step of 16 agent steps, not eight
                           # of 32: the same samples per agent step at 0.65x the cost (1.55x the agent steps in 120 s;
                           # a step is per-op overhead); held out 0.78 / 0.75 over 0-3 gaps at 560 000 steps, where
                           # eight of 32 needed 840 000 for 0.80 / 0.81 (one run each, docs/learning.md)
  learning_starts: 0       # ours: no random warm-up (the paper's setup, experiments/params/paper.yaml: 1000)
  train_freq: 1            # ours: gradient steps after every vector step of n_envs agent steps (Nature DQN: 4 agent steps)
  gradient_steps: 4        # ours: four per vector step of 16 agent steps (the replay ratio: see batch_size)
  target_update_interval: 1000  # ours: hard target update every 1000 agent steps (short budgets)
  max_grad_norm: 10.0      # ours (SB3 default): gradient-norm clip
  sigma0: 0.1              # ours (Fortunato et al. 2018's other value; their default 0.5): less noise on the layers
                           # the labels are fitted through
  per_alpha: 0.6           # ours (Schaul et al. 2016): priority exponent
  per_beta: [0.4, 1.0]     # ours (Schaul et al. 2016): importance exponent, annealed over training
  timesteps: 2000000       # ours: the schedules' length (per_beta); the default run stops at stop_steps
  seeds: [0]               # ours: one run per seed and model, each run's seed (networks, replay, episodes); make repro
                           # trains one (the budget); the learner's result is over [0, 1, 2]: dvc exp run -S 'train.seeds=[0,1,2]'
  workers: 2               # ours: runs trained side by side, one process each (each keeps torch_threads)
  models:                  # the models herdflow train trains, by name: data/models/<name>/seed-<seed>/
    predefined:            # paper: "We train one model for these two scenarios" (the lattice and pachinko goals)
      maps: [lattice-goal1, lattice-goal2, lattice-goal3, lattice-goal4, lattice-goal5, pachinko-goal1, pachinko-goal2, pachinko-goal3]
                           # paper: scenarios stage files, one drawn per episode, each with its own field (data/fields/<map>/field.json)
      ranges: {alignment: [8.0, 12.0]}  # paper: alignment 8-12, drawn uniformly per episode as eval.lattice's (ours); the rest `behaviour`
    perturbed:             # paper: the perturbed three-layer maps (docs/env.md)
      maps: perturbed      # paper: a new perturbed three-layer map per episode (scenarios.perturbation)
      field: three-layer-3gap  # paper: the unperturbed six-fence map's field serves every perturbed map
      ranges: randomization    # paper: every coefficient drawn per episode from env.randomization
  n_envs: 16               # ours: training episodes stepped together (one batched simulator)
  checkpoint_every: 20000  # ours: agent steps between checkpoints (--resume continues from the last)
  eval_every: 40000        # ours: agent steps between evaluations on held-out seeds (learning curve); each plays
                           # eval_episodes episodes of up to 2 200 decisions; they never change the training run
                           # (the same weights at every step), only which models keep: best can choose from
  eval_episodes: 16        # ours: episodes per evaluation (the same held-out episodes at every evaluation): a steadier
                           # judge of the evaluations keep: best chooses among
  keep: best               # ours: model.zip is the run's last model (last) or its best evaluation's (best, by
                           # success rate, then mean return; best_model.zip holds the best either way): the held-out
                           # rate swings between nearby checkpoints (docs/learning.md)
  budget_s: 1740           # ours: wall-clock cap of the whole run, seconds (demonstrations, pre-training, env steps;
                           # null: none): the train stage within 30 minutes of wall time (a minute left for its last
                           # evaluation and save); a machine 1.2 times slower than that stops here, earlier, with another model
  stop_steps: 560000       # ours: agent steps after which the run stops (null: at timesteps); the schedules (beta) still
                           # run over timesteps, so the run is the full run's first stop_steps steps, on any machine:
                           # the best evaluation of a 1 040 000-step run of this recipe (15 of 16; docs/learning.md);
                           # 868 s on one core of this 2-core machine (1 455 s in a slow hour)
  demos: none              # ours: demonstrations kept in the replay (DQfD): none, a rule (complex-rule, simple-rule,
                           # strombom) or a .npz file; they keep frames (experiments/params/frames.yaml): on the state
                           # observation the labels (expert) carry the rule's play instead
  expert: complex-rule     # ours: a rule (complex-rule, ...) that labels every transition the learner makes with its own action (DAgger-style), or none
  expert_roadmap_nodes: 400  # ours: roadmap nodes of that labelling rule (null: shepherds.roadmap.nodes, the rules' 80;
                             # the evaluated rules keep theirs): steadier labels (two rule copies agree on 0.8 of the
                             # states, not 0.63); 0.40 against 0.33 held out over 0-3 gaps (one run each, docs/learning.md)
  demo_episodes: 240       # ours: successful rule episodes kept as demonstrations (~200 000 transitions, 1.4 GB of frames)
  demo_seed: 2000000       # ours: seed of the demonstration episodes (apart from training and held-out seeds)
  pretrain_steps: 0        # ours: gradient steps on the demonstrations alone before the first env step (frames: 3000)
  pretrain_loss: dqfd      # ours: dqfd (TD + large margin, Hester et al. 2018) or bc (cross-entropy only)
  torch_threads: 1         # ours: torch intra-op threads (null: torch's default, the machine's cores): the state
                           # network's gradient step is too small for a second thread to pay
  record_every: 5          # ours: simulation steps between two samples of the training evaluations' recordings (record.every is the evaluation stage's)
  margin_loss_weight: 20.0 # ours (DQfD: lambda 1): weight of the supervised loss on labelled samples (0: none); the
                           # labels weigh more against the TD loss: 0.56 [0.49, 0.62] with sigma0 0.1, against 0.40 at
                           # weight 1 (one run each, 29 min; the rate swings between checkpoints, docs/learning.md)
  margin: 0.8              # DQfD (Hester et al. 2018): the demonstrator's action must lead by 0.8
  demo_bonus: 1.0          # DQfD: priority bonus epsilon_d of demonstration transitions
  n_steps: 1              # paper: one-step targets; n > 1: n-step returns in the prioritized replay (Rainbow: 3)
  expert_loss: cross_entropy  # ours (DQfD: margin): the supervised term on labelled samples; cross-entropy fitted the rule's labels faster
  label_filter: none       # ours (Nair et al. 2018's Q-filter: q_filter): the supervised term on every labelled sample (none), or only
                           # where the learner's Q-values rank the label at least as high as the action it took (q_filter)
  label_weight_final: 0.0  # ours: margin_loss_weight falls linearly to this over label_decay_steps (the labels, then the TD targets)
  label_decay_start: 0     # ours: agent steps before that fall starts
  label_decay_steps: 0     # ours: agent steps of the fall (0: no decay, margin_loss_weight throughout)
  td_loss_weight: 1.0      # ours: weight of the TD loss (0: the labels alone, DAgger-style cloning on the learner's own states)
  state_net_arch: [256, 256]  # ours: the noisy head's widths on env.observation.kind state (the frames keep the paper's network)
  precision: float32       # ours: the gradient step's arithmetic; bfloat16 = mixed precision (convolutions and hidden
                           # layers in bfloat16, Q-values, loss and Adam in float32): on a CPU with native bfloat16
                           # (AVX512-BF16) the frames learner outruns SB3's DQN (herdflow bench --only train); the state
                           # learner's small layers are slower in it (4.9 against 4.2 ms a step; docs/learning.md)
  curriculum_advance_m: 0.0  # ours: curriculum (off): training episodes start with the flock up to this many metres along the field toward the goal (a three-layer map's path is ~100 m)
  curriculum_steps: 100000   # ours: agent steps over which that largest head start falls linearly to 0
  goal_curriculum_m: 0.0     # ours: reverse curriculum (off; not with curriculum_advance_m): training episodes start
                             # up to this many metres back from the goal's edge along the field, farther as the learner wins
  goal_curriculum_grow_m: 10.0      # ours: metres the reach grows at each promotion
  goal_curriculum_promote_at: 0.5   # ours: success rate of the last window of training episodes that promotes
  goal_curriculum_window: 32        # ours: finished training episodes judged together (two per env at 16 envs)
  goal_curriculum_steps_per_m: 100.0  # ours: step limit of a curriculum episode per metre from the goal's edge, plus
                                      # one grow_m: about 3x the complex rule's pace (310 steps from the edge, 870
                                      # from 20 m, 2 537 from 50 m, 3 550 for a whole three-layer path; 16 runs each)

distill:                   # the frames learner of each train.models model, distilled from its state model (stage
                           # `distill`, herdflow.rl.distill, docs/learning.md): env.observation.kind frames, the
                           # paper's network and noisy layers, fitted to the teacher's Q-values on its own states
  models: []               # ours: the train.models models to distil ([]: none, so make repro leaves the frames
                           # models out: they add about 35 minutes; docs/learning.md gives the command)
  experiments: []          # ours: the experiments whose dqn-frames cells the pipeline plays (evaluate-dqn-frames
                           # stages, each with the frames model of eval.dqn_models)
  workers: 2               # ours: runs distilled side by side, one process each (each keeps torch_threads)
  train:                   # the train keys the students' runs change (every other is section train's)
    distill_loss_weight: 1.0   # ours: weight of KL(softmax(q_teacher / tau) || softmax(q_student)) (Rusu et al. 2016)
    distill_temperature: 1.0   # ours (Rusu et al. 2016: 0.01): the teacher's median action gap is 0.55, so 0.01 is
                               # its greedy action alone; 1.0 keeps its ranking (held-out agreement 0.58 against
                               # 0.56 at tau 0.1 after 6 500 offline steps, docs/learning.md)
    td_loss_weight: 0.0    # ours: distillation alone (> 0: TD fine-tuning on the env's reward beside it)
    teacher_drive_fraction: 0.5  # ours: the teacher drives half the first episodes (DAgger's beta), so the replay
                                 # also holds flocks herded deep into the map
    teacher_drive_steps: 100000  # ours: that share falls linearly to 0 over these agent steps
    learning_rate: 1.0e-3  # ours: a supervised fit: 2 of 16 held-out wins at 100 000 agent steps, none at 5e-4
                           # (one 15-minute run each, docs/learning.md)
    per_alpha: 0.0         # ours: uniform replay (priorities from the loss chase states the frames cannot tell apart)
    buffer_size: 100000    # ours: 100 000 frame stacks (2.8 GB a run): more states, less over-fitting
    batch_size: 64         # ours
    gradient_steps: 1      # ours: one gradient step of 64 per vector step of 16 agent steps (the update is 0.9
                           # of a vector step's time: herdflow bench --only train)
    sigma0: 0.1            # ours: the state learner's
    eval_every: 20000      # ours: agent steps between evaluations on held-out seeds (the learning curve)
    eval_episodes: 16      # ours: the train stage's
    keep: best             # ours: the best evaluation's model (the train stage's)
    stop_steps: 192000     # ours: agent steps of a student's run (12 000 gradient steps, about 15 minutes on one core)
    budget_s: 1500         # ours: wall-clock cap of a run (a slow machine stops here, with another model)

record:                    # Rerun recordings of rollouts (herdflow.record, docs/recordings.md)
  every: 20                # ours: write one sample every 20 simulation steps (1 s); the final step always.
                           # This bounds a file's size: ~N_steps / every samples per episode (the paper-scale
                           # evaluation's 11 000-step episodes: about 0.2 MB each; 5 shows a smoother replay)
  trail_steps: 200         # ours: trails show the last 200 simulation steps (10 s)
  max_episode_views: 8     # ours: a world-view tab for the first 8 episodes (all are in the overlay view)
  arrow_spacing_m: 2.0     # ours: one gradient arrow of the field every 2 m
  field_opacity: 0.6       # ours: opacity of the potential image under the map
  sheep_radius_m: 0.4      # ours: drawn sheep radius
  shepherd_radius_m: 0.6   # ours: drawn shepherd radius
  evaluate: true           # ours: the evaluate stage writes data/recordings/<experiment>-<method>/<cell>.rrd (false: none)
  train: true              # ours: the train stage writes data/recordings/train/<model>/seed-<seed>/eval-<steps>.rrd, one per periodic evaluation (false: none)

eval:                      # the paper's experiments (stages `evaluate` and `report`, docs/method.md)
  scale: paper             # paper: each experiment's `paper` episodes and step limits (fear 8000, alignment and
                           # separation-cohesion 11 000 steps; 50 runs per value, 200 per perturbed variant);
                           # "laptop" = the shorter episodes/max_steps below (ours), which cut the group-3 sweeps short
  methods: [simple-rule, complex-rule, field-flow]  # paper's rows (field-flow: the surrogate's reference row); dqn gets its own stage (dvc.yaml evaluate-dqn, which depends on the model)
  experiments: [lattice, pachinko, perturbed, fear, alignment, separation-cohesion]  # groups 1-3 (paper Figs. 5-10)
  seed: 0                  # ours: episode k of every cell uses seed + k (the same episodes for every method)
  dqn_models: {lattice: predefined, pachinko: predefined, perturbed: perturbed, fear: perturbed, alignment: perturbed, separation-cohesion: perturbed}  # paper: one model for the predefined maps (group 1), one for the perturbed maps (groups 2, 3); the model (data/models/<model>/seed-*/) of each experiment's evaluate-dqn stage; ours: the names
  workers: 2               # ours: processes a stage spreads its episodes over (results do not depend on it)
  lattice:                 # group 1 (paper Fig. 5)
    values: [1, 2, 3, 4, 5]  # paper: every goal area
    sheep: [7]             # paper
    ranges: {alignment: [8.0, 12.0]}  # paper: alignment 8-12 (drawn uniformly per episode: ours); S, C, Fe from `behaviour`
    episodes: 20           # ours: 20 runs keep the 95 % interval within about +-0.2
    max_steps: [2500, 3500, 3500, 4500, 4500]  # ours, as the paper derives them: the simple rule's mean success time per goal (6000-step runs) rounded up to 500
    paper: {episodes: 50, max_steps: [2500, 3500, 3500, 4500, 4500]}  # paper: 50 tests per goal, 1000-6000 steps per goal from the simple rule
  pachinko:                # group 1 (paper Fig. 5)
    values: [1, 2, 3]      # paper: every goal area (the field stage optimises goals 1-3)
    sheep: [7]             # paper
    ranges: {alignment: [8.0, 12.0]}  # paper
    episodes: 20           # ours
    max_steps: 6000        # paper: 1000-6000 (the authors' pachinko.sh budget)
    paper: {episodes: 50, max_steps: 6000}  # paper
  perturbed:               # group 2 (paper Fig. 6): every episode its own seeded perturbed map
    values: [0, 1, 2, 3]   # paper: gap variants 0-3
    sheep: [7, 8]          # paper
    ranges: {alignment: [13.0, 17.0]}  # paper: alignment 13-17
    map_seed: 2024         # ours: = scenarios.seed, so maps 0-3 are the scenarios stage's p000-p003 files
    episodes: 50           # ours: 50 held-out maps per variant, the learned shepherd's yardstick (95 % interval within about +-0.14)
    max_steps: 11000       # paper
    paper: {episodes: 200, max_steps: 11000}  # paper: 200 tests per variant, 11000 steps
  fear:                    # group 3 (paper Fig. 7): fixed six-fence three-layer map
    values: [5.0, 10.0, 15.0, 20.0, 25.0]  # paper: fear 5-25 (step 5: ours)
    sheep: [3]             # paper
    ranges: {}             # ours: the other coefficients fixed (`behaviour`)
    episodes: 20           # ours
    max_steps: 4000        # ours
    paper: {episodes: 50, max_steps: 8000}  # paper: 8000 steps; 50 tests per value: ours (as the goal maps)
  alignment:               # group 3 (paper Fig. 8)
    values: [5.0, 10.0, 15.0, 20.0]  # ours: the paper's sweep values are not given
    sheep: [8]             # paper
    ranges: {}             # ours
    episodes: 20           # ours
    max_steps: 5000        # ours
    paper: {episodes: 50, max_steps: 11000}  # ours: 50 tests; paper: 11000 steps for 8 sheep
  separation-cohesion:     # group 3 (paper Figs. 9-10): [separation, cohesion] pairs
    values: [[0.5, 3.0], [1.0, 5.0], [1.5, 7.0]]  # ours: the ends and middle of the training ranges
    sheep: [8]             # paper
    ranges: {}             # ours
    episodes: 20           # ours
    max_steps: 5000        # ours
    paper: {episodes: 50, max_steps: 11000}  # ours: 50 tests; paper: 11000 steps for 8 sheep

report:                    # the report stage: figures, report.md, viewer pictures
  screenshots: true        # ours: embed one headless Rerun viewer picture per experiment group (needs a Vulkan driver, `make viewer-deps`; without one the report says why)
  methods: [complex-rule, simple-rule, dqn, field-flow, strombom]  # ours: a group's picture shows a recorded cell of the first of these that has one
  window_size: 1200x800    # ours: the viewer window of the pictures
engine: local              # ours: where a stage's pieces run: local (this machine's processes: the *.workers above) or
                           # ray (a Ray cluster, section ray: docs/cluster.md); the same numbers either way
ray:                       # the cluster of engine: ray (pip install -e '.[ray]')
  address: ""              # ours: the head node HOST:PORT (`ray start --head` prints it) or auto; "" starts a Ray
                           # instance on this machine for each command
  num_cpus: 0              # ours: that local instance's CPUs (0: the machine's cores)
  max_retries: 3           # ours: times a task runs again when its worker process dies
  connect_timeout_s: 5     # ours: seconds to wait for the head node before giving up
