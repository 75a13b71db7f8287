"""The names of everything an annotator can ask for: a hotkey, a button, a click.

Panels and hotkeys name an :class:`Action`; the session maps each one to the bound method
that does it (``AnnotatorSession.actions``), so every caller and every handler is plain
code a linter follows. The value is what the action trace prints (``TEELAB_UI_TRACE``).
"""

from __future__ import annotations

from enum import StrEnum


class Action(StrEnum):
    # the queue
    FIRST_IMAGE = "first_image"
    NEXT_IMAGE = "next_image"
    PREVIOUS_IMAGE = "previous_image"
    OPEN_IMAGE = "open_image"
    SET_MODE = "set_mode"
    DONE = "done"
    RELOAD_IMAGE = "reload_image"
    # labels and review
    RELABEL = "relabel"
    SET_CLASS_NUMBER = "set_class_number"
    ACCEPT = "accept"
    ACCEPT_TASK = "accept_task"
    REJECT = "reject"
    REJECT_TASK = "reject_task"
    ACCEPT_ABOVE = "accept_above"
    SELECT_FINDING = "select_finding"
    # geometry
    DELETE = "delete"
    DELETE_SHAPE = "delete_shape"
    BRING_TO_TOP = "bring_to_top"
    SEND_DOWN = "send_down"
    CLICK = "click"
    MOVE_VERTEX = "move_vertex"
    START_DRAWING = "start_drawing"
    BOX_TO_MASK = "box_to_mask"
    FINISH_DRAWING = "finish_drawing"
    CANCEL = "cancel"
    UNDO = "undo"
    # the pile tools
    SPLIT_TOOL = "split_tool"
    MERGE = "merge"
    BRUSH_TOOL = "brush_tool"
    ERASER_TOOL = "eraser_tool"
    BRUSH_BIGGER = "brush_bigger"
    BRUSH_SMALLER = "brush_smaller"
    STROKE = "stroke"
    SEPARATE_TOOL = "separate_tool"
    # grasp points
    NEXT_GRASP = "next_grasp"
    ACCEPT_GRASP = "accept_grasp"
    REJECT_GRASP = "reject_grasp"
    MOVE_GRASP = "move_grasp"
    TOGGLE_GRASPS = "toggle_grasps"
    REDO = "redo"
    # the view
    CYCLE_TASK = "cycle_task"
    TOGGLE_OVERLAY = "toggle_overlay"
    FIT_VIEW = "fit_view"
    SHOW_HELP = "show_help"
    SWITCH_ANNOTATOR = "switch_annotator"
    # side panels
    PREANNOTATE = "preannotate"
    RETRAIN = "retrain"
    EXPORT = "export"
