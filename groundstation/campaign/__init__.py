"""Dry-run campaigns: many seeded simulated perches over a grid of conditions, on Dask.

A campaign spec (TOML, :mod:`.spec`) names a profile, the conditions to sweep and how many
seeded runs each cell gets; :mod:`.plan` turns it into runs, each with the exact
``groundstation fly --sim`` command that replays it; :mod:`.engine` runs them on a Dask cluster
(a local one by default), each in a fresh process forked from a warmed-up one
(:mod:`.isolation`), and appends one row per run to a CSV table as it finishes (:mod:`.table`),
so a killed campaign resumes; :mod:`.report` turns the table into a page and a picture.

This is a composition-level package: it calls the pipeline through its public surface and no
subsystem imports it. See docs/campaign.md.
"""
