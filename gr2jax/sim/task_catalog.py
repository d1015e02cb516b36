"""The 34 CALVIN tasks: names in CALVIN's draw order and their categories.

The order matters: the evaluation-sequence generator draws from this list with numpy's legacy
RNG (see gr2jax/eval/sequences.py), so changing it changes the 1000 sequences.
"""

TASK_NAMES: tuple[str, ...] = (
    "rotate_red_block_right",
    "rotate_red_block_left",
    "rotate_blue_block_right",
    "rotate_blue_block_left",
    "rotate_pink_block_right",
    "rotate_pink_block_left",
    "push_red_block_right",
    "push_red_block_left",
    "push_blue_block_right",
    "push_blue_block_left",
    "push_pink_block_right",
    "push_pink_block_left",
    "move_slider_left",
    "move_slider_right",
    "open_drawer",
    "close_drawer",
    "lift_red_block_table",
    "lift_red_block_slider",
    "lift_red_block_drawer",
    "lift_blue_block_table",
    "lift_blue_block_slider",
    "lift_blue_block_drawer",
    "lift_pink_block_table",
    "lift_pink_block_slider",
    "lift_pink_block_drawer",
    "place_in_slider",
    "place_in_drawer",
    "stack_block",
    "unstack_block",
    "turn_on_lightbulb",
    "turn_off_lightbulb",
    "turn_on_led",
    "turn_off_led",
    "push_into_drawer",
)
TASK_INDEX: dict[str, int] = {name: i for i, name in enumerate(TASK_NAMES)}
BLOCK_COLOURS: tuple[str, ...] = ("red", "blue", "pink")


def task_category(name: str) -> int:
    """CALVIN's task category (1..11); a sequence never repeats a category."""
    if name not in TASK_INDEX:
        raise KeyError(f"unknown task {name!r}; expected one of {', '.join(TASK_NAMES)}")
    if name.startswith(("rotate_", "push_")) and name != "push_into_drawer":
        return 1
    if name.startswith("move_slider"):
        return 2
    if name in ("open_drawer", "close_drawer"):
        return 3
    if name.startswith("lift_"):
        return {"table": 4, "slider": 5, "drawer": 6}[name.rsplit("_", 1)[1]]
    if name.startswith("place_in_"):
        return 7
    if name.startswith("turn_"):
        return 8
    return {"push_into_drawer": 9, "stack_block": 10, "unstack_block": 11}[name]


TASK_CATEGORIES: tuple[int, ...] = tuple(task_category(n) for n in TASK_NAMES)
