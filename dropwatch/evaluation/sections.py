"""Running one section of the report: on the context's rig, or from its recorded dataset."""

from __future__ import annotations

import importlib

from dropwatch.evaluation.section_index import SECTIONS, section_keys

__all__ = ["SECTIONS", "run_section", "section_keys"]


def run_section(key: str, ctx):
    if getattr(ctx, "dataset", None) is not None:
        # Recorded frames, not a rig: each section is measured from the dataset's rows, or
        # reported as unavailable with the reason (see the dataset subpackage).
        from dropwatch.evaluation import dataset

        return dataset.run_section(key, ctx)
    module = importlib.import_module(f".{SECTIONS[key]}", __package__)
    return module.run(ctx)
