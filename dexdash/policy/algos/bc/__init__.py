"""robomimic's `bc`: an MLP (or BC-RNN) with a deterministic, Gaussian or GMM head."""
