"""Command-line tools (console scripts): demo, benchmark."""
