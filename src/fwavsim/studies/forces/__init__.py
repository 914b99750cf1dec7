"""The force-learning study: :mod:`.data` samples flights, :mod:`.study` trains and scores the
networks, :mod:`.figures` draws the results."""
