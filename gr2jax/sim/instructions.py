"""Language instructions for the 34 tasks: training paraphrases and one held-out eval phrasing.

CALVIN trains on several paraphrases per task (389 in all, 7 to 20 a task) and evaluates with one
fixed instruction per task that never occurs in training, so a score measures some language
generalisation rather than string matching. We follow the same protocol with our own wording:
lower case and without punctuation, like CALVIN's. The held-out phrasings quoted in the CALVIN
reference (open_drawer, turn_on_led, lift_red_block_slider, push_into_drawer) are used as is, so
that those four read exactly as in CALVIN's evaluation.

The 18 block tasks share colour templates, which keeps the three colours phrased alike (a model
should not learn that one colour is described differently from another).
"""

from __future__ import annotations

import numpy as np

from gr2jax.sim.task_catalog import BLOCK_COLOURS, TASK_NAMES

# ---- colour-templated block tasks -----------------------------------------------------------

_ROTATE_TRAIN = {
    "right": (
        "rotate the {c} block to the right",
        "turn the {c} block right",
        "grasp the {c} block and rotate it right",
        "twist the {c} block towards the right",
        "take the {c} block and turn it to the right",
        "rotate the {c} block clockwise",
        "spin the {c} block a bit to the right",
        "give the {c} block a right turn",
        "pick the {c} block and rotate it rightwards",
    ),
    "left": (
        "rotate the {c} block to the left",
        "turn the {c} block left",
        "grasp the {c} block and rotate it left",
        "twist the {c} block towards the left",
        "take the {c} block and turn it to the left",
        "rotate the {c} block counterclockwise",
        "spin the {c} block a bit to the left",
        "give the {c} block a left turn",
        "pick the {c} block and rotate it leftwards",
    ),
}
_ROTATE_EVAL = {
    "right": "hold the {c} block and swivel it to the right side",
    "left": "hold the {c} block and swivel it to the left side",
}

_PUSH_TRAIN = {
    "right": (
        "push the {c} block to the right",
        "slide the {c} block right",
        "nudge the {c} block towards the right",
        "shove the {c} block to the right side",
        "move the {c} block rightwards by pushing it",
        "push the {c} block rightwards",
        "give the {c} block a push to the right",
        "slide the {c} block over to the right",
    ),
    "left": (
        "push the {c} block to the left",
        "slide the {c} block left",
        "nudge the {c} block towards the left",
        "shove the {c} block to the left side",
        "move the {c} block leftwards by pushing it",
        "push the {c} block leftwards",
        "give the {c} block a push to the left",
        "slide the {c} block over to the left",
    ),
}
_PUSH_EVAL = {
    "right": "go right with the {c} block by pushing it along the table",
    "left": "go left with the {c} block by pushing it along the table",
}

_LIFT_TRAIN = {
    "table": (
        "lift the {c} block from the table",
        "pick up the {c} block on the table",
        "grasp the {c} block and lift it off the table",
        "take the {c} block from the table",
        "raise the {c} block lying on the table",
        "pick the {c} block up off the desk",
        "grab the {c} block from the table and hold it up",
        "lift up the {c} block sitting on the table",
    ),
    "slider": (
        "lift the {c} block from the slider",
        "pick up the {c} block in the sliding cabinet",
        "grasp the {c} block inside the slider and lift it",
        "take the {c} block out of the slider",
        "raise the {c} block from the cabinet shelf",
        "pick the {c} block up from the sliding door cabinet",
        "grab the {c} block lying in the slider",
        "lift up the {c} block from inside the cabinet",
    ),
    "drawer": (
        "lift the {c} block from the drawer",
        "pick up the {c} block in the drawer",
        "grasp the {c} block inside the drawer and lift it",
        "take the {c} block out of the drawer",
        "raise the {c} block from the drawer",
        "pick the {c} block up out of the open drawer",
        "grab the {c} block lying in the drawer",
        "lift up the {c} block from inside the drawer",
    ),
}
_LIFT_EVAL = {
    "table": "hold the {c} block up after picking it from the table top",
    "slider": "lift the {c} block from the sliding cabinet",  # CALVIN's own wording (for red)
    "drawer": "get the {c} block up out of the drawer and keep holding it",
}


def _block_tasks() -> tuple[dict[str, tuple[str, ...]], dict[str, str]]:
    """Expand the colour templates into per-task train and eval instructions."""
    train: dict[str, tuple[str, ...]] = {}
    evals: dict[str, str] = {}
    for colour in BLOCK_COLOURS:
        for verb, train_t, eval_t in (
            ("rotate", _ROTATE_TRAIN, _ROTATE_EVAL),
            ("push", _PUSH_TRAIN, _PUSH_EVAL),
        ):
            for side in ("right", "left"):
                task = f"{verb}_{colour}_block_{side}"
                train[task] = tuple(t.format(c=colour) for t in train_t[side])
                evals[task] = eval_t[side].format(c=colour)
        for where, phrases in _LIFT_TRAIN.items():
            task = f"lift_{colour}_block_{where}"
            train[task] = tuple(t.format(c=colour) for t in phrases)
            evals[task] = _LIFT_EVAL[where].format(c=colour)
    return train, evals


# ---- scene tasks ----------------------------------------------------------------------------

_SCENE_TRAIN: dict[str, tuple[str, ...]] = {
    "move_slider_left": (
        "move the slider to the left",
        "push the sliding door to the left",
        "slide the door of the cabinet left",
        "shift the sliding door to the left side",
        "pull the slider towards the left",
        "move the sliding door leftwards",
        "open the cabinet by sliding the door left",
        "drag the door of the cabinet to the left",
    ),
    "move_slider_right": (
        "move the slider to the right",
        "push the sliding door to the right",
        "slide the door of the cabinet right",
        "shift the sliding door to the right side",
        "pull the slider towards the right",
        "move the sliding door rightwards",
        "open the cabinet by sliding the door right",
        "drag the door of the cabinet to the right",
    ),
    "open_drawer": (
        "open the drawer",
        "pull the drawer open",
        "slide the drawer out",
        "grab the drawer handle and pull",
        "pull out the drawer",
        "open up the drawer",
        "draw the drawer out towards you",
        "make the drawer open",
    ),
    "close_drawer": (
        "close the drawer",
        "push the drawer shut",
        "slide the drawer in",
        "push the drawer closed",
        "shut the drawer",
        "push in the drawer",
        "close up the drawer",
        "press the drawer back into the desk",
    ),
    "place_in_slider": (
        "place the block in the slider",
        "put the grasped block into the sliding cabinet",
        "drop the block inside the slider",
        "set the block down in the cabinet",
        "put the object you hold into the slider",
        "store the block in the sliding cabinet",
        "place what you are holding on the cabinet shelf",
        "release the block inside the sliding cabinet",
    ),
    "place_in_drawer": (
        "place the block in the drawer",
        "put the grasped block into the drawer",
        "drop the block inside the drawer",
        "set the block down in the drawer",
        "put the object you hold into the drawer",
        "store the block in the drawer",
        "place what you are holding into the open drawer",
        "release the block inside the drawer",
    ),
    "stack_block": (
        "stack the blocks",
        "place the block on top of another block",
        "put the grasped block onto the other block",
        "stack the block you hold on a block",
        "build a tower of two blocks",
        "set the block down on top of the other one",
        "pile the block on another block",
        "put one block on top of the other",
    ),
    "unstack_block": (
        "unstack the blocks",
        "take the top block off the stack",
        "remove the block from the top of the other",
        "take the stack apart",
        "lift the upper block off the stack",
        "separate the stacked blocks",
        "take off the block that sits on the other one",
        "remove the top block and set it on the table",
    ),
    "turn_on_lightbulb": (
        "turn on the lightbulb",
        "switch the light bulb on",
        "move the switch to turn on the yellow lamp",
        "flip the switch up to light the bulb",
        "turn the yellow light on",
        "switch on the lamp",
        "push the switch so the bulb lights up",
        "make the lightbulb glow",
    ),
    "turn_off_lightbulb": (
        "turn off the lightbulb",
        "switch the light bulb off",
        "move the switch to turn off the yellow lamp",
        "flip the switch down to darken the bulb",
        "turn the yellow light off",
        "switch off the lamp",
        "push the switch so the bulb goes dark",
        "make the lightbulb stop glowing",
    ),
    "turn_on_led": (
        "turn on the led",
        "press the button to switch on the green light",
        "push the button so the led lights up",
        "switch the led on",
        "turn the green light on",
        "press the button to light the led",
        "make the led glow green",
        "push down the button to turn the led on",
    ),
    "turn_off_led": (
        "turn off the led",
        "press the button to switch off the green light",
        "push the button so the led goes dark",
        "switch the led off",
        "turn the green light off",
        "press the button to darken the led",
        "make the led stop glowing",
        "push down the button to turn the led off",
    ),
    "push_into_drawer": (
        "push the block into the drawer",
        "slide the block on the table into the drawer",
        "shove the block off the table into the open drawer",
        "push the block so it drops into the drawer",
        "sweep the block into the drawer",
        "nudge the block over the edge into the drawer",
        "push the block along the table until it falls in the drawer",
        "slide the block over so that it lands in the drawer",
    ),
}

_SCENE_EVAL: dict[str, str] = {
    "move_slider_left": "bring the sliding panel over to the left side",
    "move_slider_right": "bring the sliding panel over to the right side",
    "open_drawer": "pull the handle to open the drawer",  # CALVIN's own wording
    "close_drawer": "push on the handle until the drawer is closed",
    "place_in_slider": "let go of the block once it is in the sliding cabinet",
    "place_in_drawer": "let go of the block once it is in the drawer",
    "stack_block": "rest the block you carry on top of a block on the table",
    "unstack_block": "pick the upper block off the pile and put it beside the other",
    "turn_on_lightbulb": "use the switch to make the yellow bulb light up",
    "turn_off_lightbulb": "use the switch to make the yellow bulb go out",
    "turn_on_led": "press the button to turn on the led light",  # CALVIN's own wording
    "turn_off_led": "press the button to turn off the led light",
    "push_into_drawer": "slide the block that it falls into the drawer",  # CALVIN's own wording
}


def _assemble() -> tuple[dict[str, tuple[str, ...]], dict[str, str]]:
    """All 34 tasks, keyed in CALVIN's task order."""
    block_train, block_eval = _block_tasks()
    train = {**block_train, **_SCENE_TRAIN}
    evals = {**block_eval, **_SCENE_EVAL}
    return {t: train[t] for t in TASK_NAMES}, {t: evals[t] for t in TASK_NAMES}


TRAIN_INSTRUCTIONS, EVAL_INSTRUCTION = _assemble()


def normalise(text: str) -> str:
    """The form in which two instructions count as the same: lower case, single spaces."""
    return " ".join(text.lower().split())


def sample_train_instruction(task: str, rng: np.random.Generator) -> str:
    """A uniformly drawn training paraphrase of ``task``.

    ``rng`` is a numpy Generator so that data loading stays reproducible from its seed.
    """
    if task not in TRAIN_INSTRUCTIONS:
        raise KeyError(f"unknown task {task!r}; expected one of {', '.join(TASK_NAMES)}")
    phrases = TRAIN_INSTRUCTIONS[task]
    return phrases[int(rng.integers(len(phrases)))]
