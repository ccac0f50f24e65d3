# Ours on the embedded default data: configs/synthetic_chair.yaml's 4000 procedural chairs and
# 30 epochs, with five of the quick chairs' settings (He init, sigma_0 = 0.05, a 500-step KL warm-up,
# lr 2e-3, the fitted sampling prior) at their feature 128, and free bits (1 nat a latent
# dimension). At StructureNet's 256 the five settings collapse on these chairs; at 128 they
# reconstruct as well as StructureNet's settings with more diverse samples, and free bits make
# the posterior informative from the start: coverage 0.205 against 0.080, leaves a sample level
# with the test chairs' (README, "Our settings on the default data collapse").
extends: synthetic_chair

model:
  encoder_init: he
  decoder_init: he
  posterior_logvar_init: -6.0
  feature_size: 128
  hidden_size: 128
  kl_free_nats: 1.0

train:
  lr: 2.0e-3
  kl_warmup_steps: 500

sample:
  prior: fitted
