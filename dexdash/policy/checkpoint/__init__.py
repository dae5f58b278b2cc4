"""robomimic checkpoint files: the safe reader and writer (`file`, `torch_file`), configs
(`config`), the forms of robomimic's versions (`robomimic_form`), normalisation
(`normalize`), what a checkpoint's policy observes (`obs_spec`) and its weights into a network
(`weights`). Torch-free."""
