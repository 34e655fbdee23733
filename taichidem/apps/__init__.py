"""Apps: thin command-line and window programs that compose library calls (python -m taichidem.apps.NAME)."""
