# StructureNet's box VAE on PartNet chairs with MOI + Hover Penalty in the loss (the paper's
# setting: weights 1.0, here on every shape of every batch):
#   jaxstruct train --config configs/partnet_chair_physics.yaml data.dir=/path/to/partnetdata/chair_hier
extends: partnet_chair

physics:
  enabled: true
  w_moi: 1.0
  w_hp: 1.0
  decoding: teacher_forced
