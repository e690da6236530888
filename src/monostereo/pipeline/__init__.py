"""Pipeline stages: simulate, reconstruct, accuracy, spin (numbered, resumable, file-based).

Each stage is its own module (``monostereo.pipeline.simulate`` ...); this package imports
none of them, so that loading one stage does not load the others.
"""
