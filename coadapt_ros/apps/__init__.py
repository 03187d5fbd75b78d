"""Applications: the demo, the paper's experiments, the bag repair tool."""
