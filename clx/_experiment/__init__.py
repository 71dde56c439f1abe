"""The experiment layer, one stage per module, data flowing one way (see README "Layout").

errors -> sampled -> schema -> checks -> loading        the config
sampling                                               per-sample inputs (the Plan)
histograms -> measure                                  batched simulate + per-sample measurement
store -> manifest -> merge                             chunk files, the merged results folder
runner                                                 run_experiment, resume, the watched worker
"""
