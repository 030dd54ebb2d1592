"""Files in and out: tables printed by the CLI, OpenSim tables, plots, summaries."""
