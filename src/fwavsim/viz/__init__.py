"""Looking at episodes: a Rerun recording (:mod:`fwavsim.viz.rerun_view`, needs the
``viz`` extra) and a static HTML/PNG report (:mod:`fwavsim.viz.report`)."""
