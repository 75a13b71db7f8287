"""The multi-task network: knows nothing of the store or the UI.

Rooms, each importing only the ones listed before it (and :mod:`common`):

- :mod:`model.net`: the network's layers, its task specs and how it is built;
- :mod:`model.data`: dataset folders read into batches (letterbox, augmentation, labels);
- the top level: checkpoints, composing and importing weights, the predictor and its
  post-processing, the CPU thread policy;
- :mod:`model.eval`: COCO scoring, occlusion scoring, speed and FLOPs;
- :mod:`model.train`: the loss, the training loop and its parts, experiments.
"""
