# OccOoD-compatible map for STU (the default of `occ-ingest stu`).
# Raw 2 (anomaly) -> class 20 "anomaly"; raw 1 (inlier) -> class 0, which the SemanticKITTI
# completion remap turns into 255 (ignored) because its raw id is not 0; raw 0 -> 0 (empty).
# color_map is BGR, as in SemanticKITTI's yaml files.
name: occood
labels:
  0: unlabeled
  1: inlier
  2: anomaly
color_map:
  0: [0, 0, 0]
  1: [200, 200, 200]
  2: [0, 0, 255]
learning_map:
  0: 0
  1: 0
  2: 20
learning_map_inv:
  0: 0
  20: 2
learning_ignore:
  0: false
  20: false
default_class: 0
anomaly_classes: [20]
