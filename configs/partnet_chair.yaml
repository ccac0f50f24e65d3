# StructureNet's box VAE on PartNet chairs (code/scripts/train_box_vae_chair.sh) for users who
# have StructureNet's data: set data.dir to its chair_hier/ directory, e.g.
#   jaxstruct train --config configs/partnet_chair.yaml data.dir=/path/to/partnetdata/chair_hier
data:
  source: files
  dir: data/partnetdata/chair_hier
  train_split: train_no_other_less_than_10_parts.txt
  val_split: val_no_other_less_than_10_parts.txt
  test_split: test_no_other_less_than_10_parts.txt   # eval_recon_box_ae_chair.sh / eval_gen_box_vae_chair.sh
  bucket_sizes: [16, 24, 32, 48, 64, 96, 128]        # larger shapes get one more bucket of their own

model:
  feature_size: 256
  hidden_size: 256
  max_children: 10
  decode_max_nodes: 128

train:
  epochs: 200
  batch_size: 32
  lr: 1.0e-3
  lr_decay_by: 0.9
  lr_decay_every: 500
  weight_decay: 0.0
  checkpoint_every: 500
