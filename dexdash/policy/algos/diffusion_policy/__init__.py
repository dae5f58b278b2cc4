"""robomimic's `diffusion_policy` (and DexCap's): a conditional UNet denoising action chunks."""
