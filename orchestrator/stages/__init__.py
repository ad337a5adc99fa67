"""The stages of the experiment as py_trees trees, and the numpy they judge with."""
