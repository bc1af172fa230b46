"""One module per CLI command (see ``forcelfd.cli``)."""
