"""LeRobot pretrained policies (a folder with `config.json`, `model.safetensors` and the
processors' files) acting in dexdash: `files` reads and checks the folder without torch,
`normalize` is LeRobot's normalisation, `act` its ACT network in plain torch, `policy` its
`select_action` semantics over dexdash's batch rows."""
