# A healthy generator in under 20 minutes on 2 CPU cores (compilation included): 1000
# procedural chairs of about 14 leaves (22-25 nodes; 57 distinct structures among 100
# test chairs), StructureNet's sizes (feature 256, batch 32), 40 epochs = 1000 steps.
data:
  source: synthetic
  n: 1000                    # 800 train / 100 val / 100 test
  seed: 0
  n_parts: 14
  # StructureNet's lists of the chairs with at most 10 children a node (98 % of these)
  train_split: train_no_other_less_than_10_parts.txt
  val_split: val_no_other_less_than_10_parts.txt
  test_split: test_no_other_less_than_10_parts.txt
  bucket_sizes: [26]         # one compiled step

model:
  feature_size: 256
  hidden_size: 256
  decode_max_nodes: 64
  decode_level_width: 16

train:
  epochs: 40
  batch_size: 32
  checkpoint_every: 500
  log_every: 10
