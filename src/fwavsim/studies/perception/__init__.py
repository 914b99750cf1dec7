"""The perception studies (Tables I and II): :mod:`.data` builds the splits; segmentation
(:mod:`.segmentation`, :mod:`.seg_models`, :mod:`.seg_eval`) and 3-D detection
(:mod:`.detection`, :mod:`.det_models`, :mod:`.sparse_conv`, :mod:`.det_eval`)."""
