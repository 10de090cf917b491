"""Keeping the catalogue and the data folder in step: delete a whole collection
(:mod:`.delete`), and reclaim files no catalogue row points to (:mod:`.gc`)."""
