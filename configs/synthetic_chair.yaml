# The embedded default (jaxstruct train without --config): procedural chairs generated on the
# fly, StructureNet's box-VAE defaults (code/config.py, code/train_box.py).
data:
  source: synthetic          # generate_dataset(RUN_DIR/data/synthetic_n4000_seed0, 4000, seed=0)
  dir: null                  # cache directory for generated sets (null: RUN_DIR/data)
  n: 4000                    # shapes over all splits (80 / 10 / 10 %)
  seed: 0
  n_parts: null              # natural chairs (11-48 nodes)
  train_split: train.txt
  val_split: val.txt
  test_split: test.txt
  bucket_sizes: [16, 24, 32, 48, 64]   # node-count buckets: one compiled train step each

model:                       # jaxstruct.model.config.ModelConfig (StructureNet's defaults)
  feature_size: 256
  hidden_size: 256
  max_children: 10
  max_depth: 6
  n_semantics: 58
  n_edge_types: 4
  num_gnn_iterations: 2
  num_dec_gnn_iterations: 2
  variational: true
  encoder_init: torch        # or he (see the README)
  decoder_init: torch
  kl_free_nats: 0.0
  loss_weight_box: 20.0
  loss_weight_anchor: 10.0
  loss_weight_leaf: 1.0
  loss_weight_exists: 1.0
  loss_weight_semantic: 0.1
  loss_weight_edge_exists: 1.0
  loss_weight_kldiv: 0.05
  loss_weight_sym: 1.0
  loss_weight_adj: 1.0
  unused_box_weight: 0.01
  exists_threshold: 0.5
  edge_threshold: 0.5
  leaf_threshold: 0.5
  decode_max_nodes: 64
  decode_level_width: 16
  semantics_path: null       # null: the packaged PartNet chair table

train:
  seed: 3124256514           # StructureNet's default seed
  epochs: 30                 # 3200 training shapes / 32 = 100 steps an epoch
  batch_size: 32
  lr: 1.0e-3
  lr_decay_by: 0.9           # StepLR: x0.9 every 500 optimizer steps
  lr_decay_every: 500
  weight_decay: 0.0          # StructureNet defines 1e-5 but never passes it to Adam
  kl_warmup_steps: 0         # KL weight ramp (see the README)
  ema_decay: 0.0             # > 0: also keep a parameter average, which sampling uses (README)
  checkpoint_every: 500      # StructureNet's checkpoint_interval
  keep_checkpoints: 5
  log_every: 10
  max_steps: null
  progress: true
  tensorboard: true
