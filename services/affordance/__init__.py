"""affordance: the experience store and the grasp-affordance learners (paper section 2.4)."""
