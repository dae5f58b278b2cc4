"""The torch networks the algorithms share: robomimic's and DexCap's observation encoders
(`encoders`, `obs_encoder`) and the diffusion policy's `ConditionalUnet1D` (`unet`)."""
