"""The paper's experiments as studies over one shared runner (:mod:`.runner`): parallel
episodes on the dataset machinery, a results table, its summary and figures."""
