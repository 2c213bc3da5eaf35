"""The wheel installed into a fresh venv, run as a user runs it: signals, encodings, private files."""
