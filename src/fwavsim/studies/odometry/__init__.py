"""The odometry study (Tables IV and V): :mod:`.study` flies and scores, :mod:`.lidar` runs the
LiDAR pipelines, :mod:`.vio` is our visual-inertial odometry, :mod:`.eval` the metrics and
:mod:`.report` the tables."""
