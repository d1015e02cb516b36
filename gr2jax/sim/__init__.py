"""The MJX desk world: scene, robot, renderer, batched env, tasks and scripted experts."""
