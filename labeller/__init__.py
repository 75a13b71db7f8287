"""The labelling domain: schema, dataset folders, synthetic piles, edits, review queue.

Nothing is imported here: ``from labeller import preannotate`` is the module, and a
module that imports ``labeller.geometry`` does not pull in the whole domain first.
"""
