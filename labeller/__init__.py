"""The labelling domain: schema, dataset folders, synthetic piles, edits, review queue.

Empty on purpose: importing one ``labeller.*`` module must not pull in the others (OpenCV,
pycocotools, the model), so that commands such as ``teelab models list`` start quickly.
Import what you need from its module, e.g. ``from labeller.preannotate import preannotate``.
"""
