"""The experiment layer, one stage per module, data flowing one way (README "Layout"):

    jax_setup                                  the one XLA-flag / float64 set-up
    errors, sampled -> schema -> checks -> loading   the config: parse, check, load
    sampling                                   the Plan: per-sample inputs keyed by (seed, index, name)
    histograms -> measure                      batched simulate + the per-sample measurement
    store                                      chunk files, atomic writes, summary table, sessions
    manifest -> merge                          provenance + run facts; the merged folder, ``load``
    runner                                     run_experiment, resume, run_chunk, the watched worker
    (scale-out across processes and hosts: clx/_cluster.py, Dask)

The public names are re-exported by ``clx.experiments``.
"""
