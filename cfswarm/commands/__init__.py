"""Sub-commands of the ``cfswarm`` CLI. Each module exposes NAME, HELP, add_arguments, run."""
