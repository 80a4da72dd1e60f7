"""Controllers: the paper's composite backstepping (proposed, no-do) and the quad baseline."""
