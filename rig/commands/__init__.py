"""Subcommands of the `rig` console script; see `rig.cli` for the contract each module follows."""
