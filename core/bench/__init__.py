"""Stage 4 — bench: score every method under one protocol and report it.

Takes a run (dataset + discovery + prototype sources) and a method; gives evaluations
(trainings x seeded episodes, fidelity), the VIPER baseline, the paper's tables, ablation sweeps
and figures.
"""
