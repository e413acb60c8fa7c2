"""The simulated world: top-down pymunk robots (DESIGN.md §8), its process shell and the resume/watchdog helpers."""
