# Tiny sizes for the orchestration tests, merged into params.yaml of a temporary copy of the
# repository by the flows' params_overlay. A stage added to dvc.yaml adds its own tiny settings
# here (fewest samples, steps, test images) so that the end-to-end test stays within minutes.
subjects: {n_train: 4, n_val: 2, n_test: 3}
renders: {workers: 1}
dataset:
  common: {sheet_count: 4, sheet_columns: 2, sheet_thumb: 150}
