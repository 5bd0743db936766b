"""Leaderboard reports: tables, plots, rollout videos and a static HTML site.

The input is one `Entry` per scored submission and task (entries.py), built from a job's
metrics summary by whichever store holds it (today: job folders, job_folders.py). Only
comparable entries are compared (board.py); tables.py, plots.py, video.py and site.py
each make one kind of output, and report.py writes them all into one folder.
"""
