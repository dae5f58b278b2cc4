"""LeRobot pretrained policies (a folder with `config.json`, `model.safetensors` and the
processors' files) acting in dexdash: `files` reads and checks the folder without torch,
`hub` finds it in the local Hugging Face cache (`hf://<owner>/<repo>[@<rev>]`), `archive`
extracts an uploaded tar of it, `normalize` is LeRobot's normalisation, `act` and
`diffusion` its networks in plain torch (`vision` their image encoders), `policy` its
`select_action` semantics over dexdash's batch rows."""
