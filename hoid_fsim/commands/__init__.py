"""The ``hoid-fsim`` subcommands, one module each: ``add(sub)`` declares its parser (argument
groups shared through :mod:`.common`), ``main(args) -> exit status`` runs it by calling the
library (no numerics here). :mod:`hoid_fsim.cli` puts them together."""

#: in the order ``hoid-fsim --help`` lists them
MODULES = ("run", "scenarios", "identify", "experiment", "benchmark", "bound", "regress", "nodes", "stack",
           "status", "session", "report", "export", "station", "bridge", "secure_profile")  # fmt: skip
