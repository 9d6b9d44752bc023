"""Performance benchmarks: ``python benchmarks/run.py [--quick]`` runs them all.

- :mod:`.timing` — the measurement helpers (``perf_counter_ns``, warm-up, interleaved rounds,
  median / p99);
- :mod:`.frames` — the simulated rig, its calibration and the pre-rendered frames every benchmark
  shares, and which detector plugins are installed;
- :mod:`.detection` — detection of both views on the same frames, method against method;
- :mod:`.loop` — the full monitoring loop replaying frames from memory, recording every droplet;
- :mod:`.triangulation` — 10⁴ droplets batched, and one at a time;
- :mod:`.memory` — RSS and the Python heap over a long replayed run;
- :mod:`.run` — runs them and writes ``benchmarks/results.json``; :mod:`.report` prints the
  tables.

``accuracy_grid.py`` (the paper's accuracy test) is a separate script.
"""
