"""Controller speed and closed-loop throughput against the paper's Table 2 and peer solvers,
the QP backends behind our guard, the per-sample time against the horizon and the study
throughput. Measurement only: nothing here imports the report package; the report's performance
section (``report/sections/performance.py``) renders what it computes.

Modules, by job:

* :mod:`~hpea_analysis.bench.names`: the controllers measured (``CONTROLLERS``, ``MPCS``, ``LABEL``).
* :mod:`~hpea_analysis.bench.samples`: the closed loop's controller samples, rebuilt for replay.
* :mod:`~hpea_analysis.bench.timing`: the per-sample replay timing, its statistics and
  distributions, the real-time scheduling policy.
* :mod:`~hpea_analysis.bench.peers`: the peer solvers on the same QPs and their agreement with ours.
* :mod:`~hpea_analysis.bench.agreement`: the QP backends behind our guard on every replayed
  sample (certificate, bounds, first inputs within the certified tolerance).
* :mod:`~hpea_analysis.bench.horizon`: the per-sample time against the horizon N_p.
* :mod:`~hpea_analysis.bench.study_throughput`: the study engine's runs per second on 1 and 2
  Dask workers.
* :mod:`~hpea_analysis.bench.goals`: the benchmark's goals and V18 as verdicts (data).
* :mod:`~hpea_analysis.bench.throughput`: the plant alone, steps per second.
* :mod:`~hpea_analysis.bench.run`: the whole benchmark as a document, closed-loop throughput,
  machine information, the in-report measurement, reading ``bench.json``.
* :mod:`~hpea_analysis.bench.tables`: rows of text shared by the CLI and the report.
* :mod:`~hpea_analysis.bench.command`: ``hpea bench`` / ``make bench``.
* :mod:`~hpea_analysis.bench.probes`: ``hpea bench PROBE``, one focused question each (the plant
  alone, condensed against sparse, the planning cost, MPC1's conditioning).

What is measured (``make bench`` runs :func:`~hpea_analysis.bench.run.run_benchmark` in full
through ``hpea bench``, the report a short version of it,
:func:`~hpea_analysis.bench.run.inreport_benchmark`):

* **Per-sample controller time**, measurement to command: the wall time of one
  ``Controller.step(Observation)`` call (``time.perf_counter_ns``), over the recorded
  closed-loop samples of the paper-like scenario replayed in order
  (:func:`~hpea_analysis.bench.samples.samples_from_run`,
  :func:`~hpea_analysis.bench.timing.time_controller`), whole passes until at least
  ``n_samples`` samples. Beside it PIQP's own time for the same call (``compute_timings``:
  ``run_time`` = update + solve), so the Python overhead (step time minus PIQP's time) is
  visible.
* **Peers on the same QPs** (:func:`~hpea_analysis.bench.peers.build_peers`): PIQP's sparse
  interface and OSQP on the identical condensed QP (same ``H``, ``G``, bounds; vectors from the
  same ``theta``), and a cvxpy problem built once with a ``Parameter`` for ``theta`` (the
  modelling-layer path that the paper's YALMIP stands for; PIQP dense behind it, with our
  settings, so the ratio is the modelling layer's cost). Each peer's first input is compared
  with ours (:data:`~hpea_analysis.bench.peers.PEER_TOLERANCES`); every disagreement and every
  peer failure is counted.
* **Closed-loop throughput** (:func:`~hpea_analysis.bench.run.closed_loop_throughput`): wall
  time of the whole paper scenario per controller, the real-time factor (simulated seconds per
  wall second) and plant steps per second; the plant alone by
  :func:`~hpea_analysis.bench.throughput.plant_throughput`.
* **Backends, horizons, studies**: every QP backend timed on the same replayed samples and in
  its own closed loop, and compared with the others on every sample
  (:func:`~hpea_analysis.bench.agreement.backend_agreement`); each MPC's per-sample time at
  N_p = 15 ... 120 on a short step (:func:`~hpea_analysis.bench.horizon.horizon_growth`); a
  fixed small study through the study engine on a real Dask ``LocalCluster`` of 1 and then 2
  single-threaded workers (:func:`~hpea_analysis.bench.study_throughput.study_throughput`).
* **Goals** (:data:`~hpea_analysis.bench.goals.GOALS`) with their verdicts, and V18
  (:func:`~hpea_analysis.bench.goals.v18_checks`): p99 <= 0.5 T_s and max <= T_s per controller
  over >= 10,000 samples.

Measurement conditions (recorded with every result): the garbage collector is paused inside
the timed loops (a real-time Python controller would do the same; the closed-loop runs keep
it on); the replay runs after an untimed warm-up pass (numba compilation, first PIQP setup).
``hpea bench`` may run under ``SCHED_FIFO`` (it records the policy); the report's
in-process measurement runs under the normal policy on whatever else the machine is doing.

Every wall-clock figure sits in a field ending ``_us``/``_ms``/``_s``/``_per_s`` or
``realtime_factor``, or in ``Section.timings`` (V24); verdicts derived from them too.
"""
