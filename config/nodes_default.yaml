# ROS parameters of the graph's nodes (v2g bringup passes this file to every node with
# --params-file; by hand: ros2 run v2g_ros <node> --ros-args --params-file config/nodes_default.yaml).
# `/**` applies a value to every node that declares the parameter. docs/graph.md explains each wait.
/**:
  ros__parameters:
    config: ""              # scenario YAML; empty = the package's config/scenario_default.yaml
    seed: -1                # day seed; -1 = the config's seed
    day_file: ""            # the day as .npz (v2g bringup writes one); empty = build it from config and seed
    # keys (the run's key set) and security (false: neither sign nor check) come from v2g bringup,
    # after this file; started by hand: -p keys:=DIR (v2g keys init DIR), docs/security.md
    # dso_grid
    # Longest wait per slot phase. The DSO and each allocator refuse to start unless it exceeds
    # ev_timeout_s + pos.max_rounds * pos_round_timeout_s (PoS rounds over topics; ev_timeout_s alone
    # with consensus: local or batched) and agent_timeout_s: 40 > 5 + 4 x 5 and > 10 (docs/graph.md, Lockstep).
    slot_timeout_s: 40.0
    startup_timeout_s: 120.0  # slot 0 waits for every process to start (torch import, 100s of nodes)
    result_path: ""         # dso_grid: indices JSON; pos_allocator: the EVA's day as .npz
    day: 0
    slot_period_s: 0.0      # pacing: a slot opens no sooner than this after the previous one (0 = at once)
    clock: lockstep         # lockstep (simulation, replay) | wall: slot k opens at slot 0's opening + k dt / time_scale
    time_scale: 1.0         # clock wall: simulated seconds per wall-clock second (3600: an hourly slot per second)
    # pos_allocator
    batched: false          # EvStateArray / EvSetpointArray instead of per-EV topics (also ev_battery)
    ev_timeout_s: 5.0       # an EV silent this long in a slot is marked unavailable
    agent_timeout_s: 10.0   # then the allocator holds the last projected setpoint for its agent
    consensus: topics       # PoS rounds with the EV nodes (topics) or the rule allocation in process (local)
    pos_round_timeout_s: 5.0  # wait for one round's proposal and votes (pos.max_rounds rounds per slot)
    # eva_agent
    policy: checkpoint      # checkpoint | zero | uncontrolled (documented fallbacks, no checkpoint needed)
    checkpoint: ""          # empty = the shipped checkpoints/macpo_default.pt
    # ev_battery
    ev_ids: [-1]            # EVs of eva_id to host; [-1] = all of them
    byzantine_ev_ids: [-1]  # EVs that misbehave in PoS rounds (fault tests); [-1] = none
