# A quick end-to-end check: a few hundred small synthetic chairs and a small model; about
# one and a half minutes on 2 CPU cores (450 steps), compilation included.
data:
  source: synthetic
  n: 300                     # 240 train / 30 val / 30 test
  seed: 0
  n_parts: 5                 # small chairs (about 13 nodes)
  bucket_sizes: [16]

model:
  feature_size: 32
  hidden_size: 32
  decode_max_nodes: 32
  decode_level_width: 8

train:
  epochs: 30                 # 450 steps
  batch_size: 16
  checkpoint_every: 25
  log_every: 5
