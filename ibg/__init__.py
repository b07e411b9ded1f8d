"""``ibg`` ("imitating by generating"): the command-line interface of the suite."""
