"""The lab: scenarios, datasets, scoring, plots and the command line."""
