"""gnnnav command-line interface."""
