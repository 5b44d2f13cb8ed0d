"""The plant side of the loop: the contract every plant implements (:mod:`.contract`)."""
