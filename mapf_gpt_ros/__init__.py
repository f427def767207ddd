"""mapf_gpt_ros."""
