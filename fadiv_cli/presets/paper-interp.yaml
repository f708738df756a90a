# FaDIV-Syn paper, interpolation (Sec. 4 "Training", Sec. 5.2 "Interpolation"):
# the best variant of the paper's interpolation tables (Ours-32 / F-32, planes in [1, 100]),
# RealEstate10k only, 512x288 (288p), batch 20 in total, Adam 1e-4 with betas (0.4, 0.9),
# L1 + VGG-19 perceptual loss, interpolation triplets (target between the sources, gaps uniform
# in [4, 13] frames: fadiv_cli.data.INTERP_GAP), 300k-350k iterations with the model selected by
# the validation score inside that range (best.safetensors), validation on held-out training
# sequences (the paper: 54k training / 13.5k validation sequences, i.e. 20 % held out).
# The paper gives no loss weights; lambda_1 = 1 and lambda_p = 0.1 are this program's.
description: "FaDIV-Syn paper interpolation: fadiv-32 on RealEstate10k interpolation triplets"
requires: [re10k_root, vgg_weights]
settings:
  variant: fadiv-32
  synthetic: false
  width: 512
  height: 288
  global_batch_size: 20
  iterations: 350000
  lr: 1.0e-4
  betas: [0.4, 0.9]
  loss_l1: 1.0
  loss_perceptual: 0.1
  interpolation_steps: 0
  extrapolation_prob: 0.0
  re10k_val_fraction: 0.2
  val_scenes: 256
  val_every: 5000
  checkpoint_every: 5000
  best_from_step: 300000
