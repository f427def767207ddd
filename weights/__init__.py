"""The shipped weights (default.pt, with MODEL_CARD.md), installed as package data of the
`mapf_gpt_weights` package so that code finds them with importlib.resources wherever the
project is installed (mapf_gpt_core.commands.options.DEFAULT_WEIGHTS)."""
