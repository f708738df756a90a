# FaDIV-Syn paper, extrapolation (Sec. 4 "Training", Sec. 5.1 "Extrapolation"):
# "We start from a pre-trained interpolation network and add extrapolation sequences.
# Extrapolation and interpolation triplets are mixed in the ratio 80% to 20%": the weights of a
# paper-interp run (--init-from, optimizer and step fresh), fadiv-32 (Ours-32, planes in [1, 100]),
# extrapolation triplets with sources 3-5 frames apart and the target 5-7 frames after the second
# (fadiv_cli.data.EXTRAP_SOURCE_GAP / EXTRAP_TARGET_GAP), interpolation ones with gaps in [4, 13].
# Everything else as paper-interp: RealEstate10k only, 512x288, batch 20 in total, Adam 1e-4
# (0.4, 0.9), L1 + VGG-19 perceptual loss, best validation model within 300k-350k iterations.
description: "FaDIV-Syn paper extrapolation: fadiv-32 from an interpolation network, 80 % extrapolation triplets"
requires: [re10k_root, vgg_weights, init_from]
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
  extrapolation_prob: 0.8
  re10k_val_fraction: 0.2
  val_scenes: 256
  val_every: 5000
  checkpoint_every: 5000
  best_from_step: 300000
