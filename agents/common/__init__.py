"""What every layer of :mod:`fjm_agents` shares: the commands' argument checks, the memory bound of
recorded runs, the seeds of the held-out suites."""
