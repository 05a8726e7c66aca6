# A tiny StereoHO for tests: 32^3 T-SDF, 4^3 latent cells, codebook 16 x 8, 64 px crops.
perception:
  reconstruction:
    type: stereoho
    cube_m: 0.32
    stereoho:
      grid: 32
      patch: 8
      codebook_size: 16
      embed_dim: 8
      vqvae_channels: 16
      backbone_width: 16
      crop_px: 64
      head_channels: 16
      head_blocks: 1
      head_attention: true
      query_grid: 32
      surface_m: 0.008
