"""The run files shipped with rtctl, installed as the package data rtctl.bundled_config."""
