# The quick procedural run (goal: a healthy generator in under 20 minutes on 2 CPU cores): 1000
# procedural chairs of about 14 leaves (22-25 nodes; 57 distinct structures among 100
# test chairs), StructureNet's sizes (feature 256, batch 32), 40 epochs = 1000 steps (44 min
# measured while a second run shared the 2 cores; not yet timed alone).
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
  encoder_init: he           # He init and the KL warm-up below: more coverage and distinct
  decoder_init: he           # samples than StructureNet's settings here (README); StructureNet:
                             # model.encoder_init=torch model.decoder_init=torch train.kl_warmup_steps=0
  feature_size: 256
  hidden_size: 256
  decode_max_nodes: 64
  decode_level_width: 16

train:
  epochs: 40
  kl_warmup_steps: 250       # a quarter of the run
  batch_size: 32
  checkpoint_every: 500
  log_every: 10
