"""The machinery of the run's options: `option(...)` declares a field of `dexdash.spec.EvalSpec`
(its help, its check, whether a server job takes it: `dexdash.options.option`), the checks
of its values (`dexdash.options.values`), and the command-line flags made from the
declarations (`dexdash.options.cli`)."""
