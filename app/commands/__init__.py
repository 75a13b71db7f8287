"""One module per ``teelab`` sub-command: ``add_arguments(parser)`` and ``run(args) -> int``."""

from common.errors import TeelabError

COMMANDS: dict[str, str] = {
    "synth": "write a synthetic dataset folder of t-shirt scenes",
    "import": "add images, a dataset folder or a YOLO-seg folder to the store",
    "export": "write the store as a dataset folder or YOLO-seg folders",
    "predict": "run a model on a folder of images and write a predictions folder",
    "train": "train or fine-tune the multi-task model",
    "eval": "score a model or a predictions folder with pycocotools",
    "bench": "time single-task models against one multi-task model",
    "info": "parameters and GFLOPs of a model, per backbone, neck and head",
    "compose": "build a multi-task checkpoint from single-task ones",
    "export-model": "write a checkpoint as an ONNX model (all tasks, batch dynamic)",
    "experiment": "re-run the seed paper's comparisons, or shared geometry against separate branches",
    "models": "list model versions, or promote one",
    "serve": "start the labelling UI",
    "demo": "create a demo workspace, pre-annotate it and serve it",
}


class NotAvailable(TeelabError):
    """A command whose issue has not landed yet."""

    def __init__(self, command: str) -> None:
        super().__init__(f"{command} is not available yet")
