"""The experiments (what ``hamrl experiment`` runs) and the research corner's drivers: ``core``
(training a run, the references, tables), ``paper`` (the sweeps, ablations and the bandwidth
curve), ``curves`` (Fig. 2), ``ablation`` (the bandwidth points and the swarm run), ``plots``
(the pictures). The research rules they compare against are ``sim.policies.research``."""
