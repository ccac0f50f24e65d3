# The quick procedural run (goal: a healthy generator in under 20 minutes on 2 CPU cores): 1000
# procedural chairs of about 14 leaves (22-25 nodes; 55 distinct structures among the 97 test
# chairs), batch 32 as StructureNet, feature 128 (StructureNet: 256), 76 epochs = 1900 steps.
# Why these settings and what they measure: README, "The quick chairs".
data:
  source: synthetic
  n: 1000                    # 785 train / 98 val / 97 test (StructureNet's <= 10-children lists)
  seed: 0
  n_parts: 14
  # StructureNet's lists of the chairs with at most 10 children a node (98 % of these)
  train_split: train_no_other_less_than_10_parts.txt
  val_split: val_no_other_less_than_10_parts.txt
  test_split: test_no_other_less_than_10_parts.txt
  bucket_sizes: [26]         # one compiled step

model:
  # Ours, not StructureNet's (README): He init, a narrow initial posterior, a fifth of the KL
  # weight, the KL warm-up, twice the learning rate and the fitted sampling prior below.
  # StructureNet's: model.encoder_init=torch model.decoder_init=torch model.posterior_logvar_init=null
  # model.loss_weight_kldiv=0.05 train.kl_warmup_steps=0 train.lr=1e-3 sample.prior=standard
  # (and model.box_points_backward=autodiff for the gradient's arithmetic of the README's runs)
  encoder_init: he
  decoder_init: he
  posterior_logvar_init: -6.0   # sigma = 0.05 at the start
  # StructureNet's beta is 0.05. At 0.01 these chairs' samples stand more often and keep more of
  # their parts, and the reconstructions are closer (README, "The quick chairs": three trainings)
  loss_weight_kldiv: 0.01
  # half StructureNet's 256: the step is 1.7x faster on 2 CPU cores and, measured here, learns
  # as much per step (val total 30.4 at step 1000 against 30.7 at 256)
  feature_size: 128
  hidden_size: 128
  decode_max_nodes: 64
  decode_level_width: 16
  # the box samples' gradient as two matrix products (the same gradient to float rounding): the
  # step 1.2-1.3x faster here, so the 1900 steps fit in 20 minutes; five trainings of each could
  # not tell the two apart (README, "The quick chairs"). Runs before stop 44: autodiff
  box_points_backward: matmul

train:
  epochs: 76
  lr: 2.0e-3                 # StructureNet: 1e-3; twice that learns more in this budget (README)
  kl_warmup_steps: 500
  batch_size: 32
  checkpoint_every: 500
  log_every: 10

sample:
  prior: fitted              # the Gaussian of the training posteriors' moments, not N(0, I) (README)
