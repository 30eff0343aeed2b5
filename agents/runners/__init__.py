"""What runs a controller on the plant: the one compiled closed-loop step, the episode runner
(:func:`~fjm_agents.runners.closed_loop.run_closed_loop`), the batch simulator
(:func:`~fjm_agents.runners.batch.run_batch`) and the metrics of a run."""
