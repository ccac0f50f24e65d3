# StructureNet's box VAE on PartNet chairs with MOI + Hover Penalty in the loss, on every shape
# of every batch, with the quick chairs' measured recipe (README, "The physics experiment"):
#   jaxstruct experiment physics --config partnet_chair_physics --out runs/exp_partnet data.dir=/path/to/partnetdata/chair_hier
# The paper's setting: physics.w_hp=1.0 physics.reach=0 physics.w_gap=0 physics.w_hover_gap=0 physics.decoding=teacher_forced
# physics.start_step=0 train.ema_decay=0 sample.prior=standard
extends: partnet_chair

train:
  # a parameter average over about the last 100 steps, which sampling and the experiment use for
  # both models (README: hovering samples 79.7 -> 60.7 of 97 for the baseline, 30.7 -> 23.3 for
  # the physics model, over three sample seeds)
  ema_decay: 0.99

sample:
  prior: aggregate           # the training chairs' posteriors (README, "What the physics model samples")

physics:
  enabled: true
  w_moi: 1.0
  w_hp: 0.1
  reach: 0.08
  w_gap: 0.5
  w_hover_gap: 10.0
  decoding: posterior
  decode_caps: data          # the free decodings at the training chairs' sizes (README, "Which decoding the physics sees")
  start_step: 24000          # a checkpoint of the baseline (every 500 steps), about 85 % of its 200 epochs
  warmup_steps: 500
