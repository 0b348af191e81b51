"""The benchmark that runs and compares the agents: ``slice-bench`` (``cli``), the harness that runs jobs
(``harness``), the leaderboard and its page (``report``), the speed benchmarks (``perf``), the paper's
figures (``figures``) and the scripted env checks (``scripted``)."""
