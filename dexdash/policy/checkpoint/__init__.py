"""robomimic checkpoint files: the safe reader and writer (`file`, `torch_file`), configs
(`config`), the forms of robomimic's versions (`robomimic_form`), normalisation
(`normalize`) and what a checkpoint's policy observes (`obs_spec`). Torch-free."""
