"""The retrain loop's domain work, from a run's request to a promoted model version:

- :mod:`.settings`: a workspace's retrain settings (``retrain.json``) and when the schedule
  wants a run;
- :mod:`.job`: one run, start to finish (:func:`~.job.run_retrain`);
- :mod:`.distributed`: training one run's config under ``torchrun``;
- :mod:`.progress`: the training loop's progress on the run's row;
- :mod:`.publish`: the candidate's checkpoint under its version name, and its scores;
- :mod:`.gate`: whether the candidate replaces the active version.

``app/`` launches runs as processes and watches them; it calls these.
"""
