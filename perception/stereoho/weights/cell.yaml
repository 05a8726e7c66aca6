# The sizes of the shipped StereoHO weights (perception/stereoho/weights/stereoho.pt), chosen to
# train within ~80 minutes on a shared 2-core CPU on scenes of the MuJoCo cell (README,
# "StereoHO"): 32^3 T-SDF over the 0.52 m cube (16 mm voxels, 4 cm truncation), 8^3 latent cells
# of 4^3-voxel patches, codebook 128 x 32, ResNet-18 at quarter width on 96 px crops.
perception:
  reconstruction:
    type: stereoho
    cube_m: 0.52
    stereoho:
      grid: 32
      patch: 4
      truncation_m: 0.04
      codebook_size: 128
      embed_dim: 32
      vqvae_channels: 16
      backbone_width: 16
      crop_px: 96
      crop_pad: 1.3
      head_channels: 32
      head_blocks: 1
      head_attention: true
      query_grid: 52
      surface_m: 0.008
