"""Training over the graph's topics: the agents' rollouts (rollout), the trainer (trainer) and its
node (trainer_node), the eva_agent's training session (session) and the check against the
in-process run (training_check). See docs/bags.md "Training over topics"."""
