"""mapf_gpt_core."""
