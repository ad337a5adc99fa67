"""The ``scaffold`` command line: parser.py (every command and option), app.py (dispatch and
exit codes), connect.py (reaching the stack), common.py (what the commands share), and one
module of commands per area (stack, scene, grasp, imitation, imitation_eval, curriculum,
sweep). Nothing is imported here, so importing one part loads only what it needs."""
