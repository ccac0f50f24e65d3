# The quick procedural run with MOI + Hover Penalty in the loss (Koch et al. 2021, weights 1.0):
#   jaxstruct train --config configs/quick_chair_physics.yaml --out runs/quick_physics
# Everything else is configs/quick_chair.yaml.
extends: quick_chair

physics:
  enabled: true
  w_moi: 1.0
  w_hp: 1.0
  decoding: teacher_forced   # the reconstruction's leaf boxes; prior / both also score free decodings of z ~ N(0, I) (README)
  max_parts: 0               # 0: the largest training chair's leaf count, bucketed (8, 12, 16, 24, ...)
  max_vertices: 0            # 0: 12 interface vertices per part; larger shapes are left out and counted
  fraction: 1.0              # every shape of every batch (the seed paper: 0.125)
  start_step: 250            # the random network piles every part in one place (MOI ~600 a chair, HP ~10);
  warmup_steps: 250          # from the start the physics swamps the reconstruction, so it comes in after
                             # the KL warm-up and ramps up over 250 steps (metrics log it throughout)
  host: callback             # interfaces from inside the jitted step (host: prepass runs a forward pass first)
