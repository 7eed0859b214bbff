"""Training-only supervision, attached to the policy as named loss hooks. Never imported at deployment."""
