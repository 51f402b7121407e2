# FE-Fusion-VPR model configuration (see models/README.md). Every key is listed; an
# unknown key is an error. Build: fe_fusion_vpr_ros.network.build_model('single_scale_no_attention').
name: single_scale_no_attention
# The ablation's baseline row: no CBAM and one scale. Scale 16 (M2, stride 16), because it is
# the middle of the three MSF maps and the stride of NetVLAD's own conv5 features (VGG16);
# the paper text available to this project does not state which single scale the row used.
description: 'Ablation - single scale (M2, 16x16 at 256x256, stride 16) without attention'
modalities: [frame, event]  # frame (1 ch grayscale), event (2 ch ON/OFF counts)
attention: false          # CBAM in TSFE-Net and on S1, S2
scales: [16]              # MSF maps by side at 256x256: 8 (M1), 16 (M2), 32 (M3)
aggregation: concat       # drw (DRW-Net) or concat (concatenation in length)
netvlad_clusters: 128     # K per scale
fusion_channels: 256      # channels of M1, M2, M3
input:                    # network input size, multiples of 32
  height: 256
  width: 256
normalization:            # applied by preprocessing, stored in checkpoints
  frame_mode: local_contrast  # fixed, image or local_contrast (bench/results/bench_normalization.md)
  local_sigma_px: 8.0     # local_contrast: Gaussian local mean and deviation, px at a 256-px width
  contrast_floor: 10.0    # local_contrast: divide by local deviation + floor x the reference below
  floor_reference: noise  # the frame's sensor-noise deviation (or frame_deviation); bench_normalization_noise
  frame_mean: 0.449       # fixed: gray in [0, 1] -> (gray - mean) / std
  frame_std: 0.226
  event_mode: clip        # clip, or rate (counts / their mean over pixels with events first)
  event_count_clip: 10.0  # counts -> min(count, clip) / clip
