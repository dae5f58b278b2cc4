"""What acts in an episode, from its agent string: the parser (`ref`), one resolver per
kind (`loader`), checkpoint files and downloads (`files`, `download`) and the agents that
are not checkpoints (`expert`, `replay`, `remote` with its `obs_map`)."""
