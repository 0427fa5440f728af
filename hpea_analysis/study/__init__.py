"""Studies: many closed-loop runs over scenarios, plant uncertainty, noise and delay.

``spec`` reads and validates a study file, ``plan`` turns it into the list of runs with their
seeds, ``noise`` perturbs what a controller sees, ``run`` computes one row, ``store`` keeps the
rows in SQLite, ``engine`` runs the missing rows on Dask, ``summary`` answers the paper's
claims from a finished store.
"""
