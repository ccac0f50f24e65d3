# Ours on the embedded default data: configs/synthetic_chair.yaml's 4000 procedural chairs and
# 30 epochs, with the quick chairs' five settings (He init, sigma_0 = 0.05, a 500-step KL warm-up,
# lr 2e-3, the fitted sampling prior) at their feature 128. At StructureNet's 256 the same
# settings collapse on these chairs; at 128 they reconstruct as well as StructureNet's settings
# with more diverse samples (README, "Our settings on the default data collapse").
extends: synthetic_chair

model:
  encoder_init: he
  decoder_init: he
  posterior_logvar_init: -6.0
  feature_size: 128
  hidden_size: 128

train:
  lr: 2.0e-3
  kl_warmup_steps: 500

sample:
  prior: fitted
