"""Command-line tools on top of the libraries and the node (``sparse-enhance SUBCOMMAND``)."""
