"""Speed benchmarks (``slice-bench perf``): the env against its bare-MuJoCo ceiling and a Gymnasium peer, the latent agent's latency.

``env_suite`` runs ``perf env`` from ``env`` (steps/s, the loaded case, the vector env, snapshots),
``ceiling``, ``peer``, ``agreement`` (the fidelities' execution error) and ``profile``; ``latent``
times ``perf perception`` and ``perf planner``; ``common`` holds what they share.
"""
