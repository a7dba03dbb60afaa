"""The operator console: model, web server, terminal UI, clips and its node."""
