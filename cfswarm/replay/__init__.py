"""Replaying a recording: in Rerun (``rerun_view``), as a report, or by recomputing it.

``rerun_view.write_rerun`` logs a recording to a Rerun stream; ``blueprint`` names its entity
paths and lays out the views; ``flight`` reads the recording into arrays in one pass (with
``fast_mcap`` for the raw messages and ``arrow_json`` for bulk JSON); ``series`` derives the
plotted series (no Rerun); ``recorded_fleet`` rebuilds the fleet a run was made with. Nothing is
imported here: Rerun and matplotlib load only when a replay needs them.
"""
