"""Leaderboard reports: tables, plots, rollout videos and a static HTML site.

The input is one `Entry` per scored submission and task (entries.py), built from a job's
metrics summary from the results store (store_entries.py). Only
comparable entries are compared (board.py); tables.py, plots.py, video.py and site.py
each make one kind of output, and report.py writes them all into one folder.
"""
