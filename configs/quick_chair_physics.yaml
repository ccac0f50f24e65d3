# The quick procedural run with MOI + Hover Penalty in the loss (Koch et al. 2021), as measured in
# the README's physics experiment:
#   jaxstruct experiment physics --config quick_chair_physics --out runs/exp_quick   (about 50 minutes)
# Everything else is configs/quick_chair.yaml. The paper's setting is one override away:
#   physics.w_hp=1.0 physics.reach=0 physics.w_gap=0 physics.w_hover_gap=0 physics.decoding=teacher_forced
#   physics.start_step=250 physics.warmup_steps=250 train.ema_decay=0 train.epochs=76 sample.prior=standard
extends: quick_chair

model:
  # StructureNet's beta, with which the README's experiment was measured (quick_chair's 0.01 came
  # after it, in stop 38; the experiment has not been run at 0.01)
  loss_weight_kldiv: 0.05
  # autodiff's box-sample gradient, with which the experiment was measured (quick_chair's matmul,
  # stop 44, came after it: a training is chaotic in its rounding, so the runs would differ)
  box_points_backward: autodiff

train:
  # a parameter average over about the last 100 steps, which sampling and the experiment use for
  # both models (README: hovering samples 79.7 -> 60.7 of 97 for the baseline, 30.7 -> 23.3 for
  # the physics model, over three sample seeds)
  ema_decay: 0.99
  # 2200 steps for both models (quick_chair: 1900), so 700 physics steps from start_step 1500
  # (README: the recon chamfer's cost 4.4 % -> 0.3 % at w_hover_gap 5)
  epochs: 88

sample:
  # the training chairs' posteriors themselves, which the physics trains the decoder on, for both
  # models (README, "What the physics model samples": hovering 10.7 -> 0.3 of 97 for the physics
  # model, 64.3 -> 61.3 for the baseline); quick_chair's fitted Gaussian is sample.prior=fitted
  prior: aggregate

physics:
  enabled: true
  w_moi: 1.0
  # with real gradients the paper's HP weight 1.0 swamps the reconstruction (HP ~5 a chair:
  # the generator collapsed to 9 structures, README); gaps within reach are closed by w_gap
  w_hp: 0.1
  reach: 0.08                # parts this close count as touching, and their loaded gaps ...
  w_gap: 0.5                 # ... are closed (the repair's gap term; 10 wrecked the reconstruction)
  # each hovering cluster's closest gap pulled shut (README, "What the physics model samples": at
  # 5 / 10 / 20, hovering 3.0 / 0.3 / 0.0 of 97 at recon chamfer +0.3 / +2.0 / +7.2 %)
  w_hover_gap: 10.0
  decoding: posterior        # free decodings of the posterior samples: what the fitted prior samples
  decode_caps: data          # ... at the training chairs' sizes, not the model's caps (README: 2.16x, not 5.56x)
  max_parts: 0               # 0: the largest training chair's leaf count, bucketed (8, 12, 16, 24, ...)
  max_vertices: 0            # 0: 12 interface vertices per part; larger shapes are left out and counted
  fraction: 1.0              # every shape of every batch (the seed paper: 0.125)
  start_step: 1500           # a baseline checkpoint: the experiment forks the physics model from it
  warmup_steps: 100          # (README: from step 250 the physics held the reconstruction back)
  host: callback             # interfaces from inside the jitted step (host: prepass runs a forward pass first)
