# A high-level setpoint for fwavsim's onboard controller: where the vehicle should be, and
# how it should be moving there (world frame, z up, SI units).

# stamp: sim time of the setpoint; frame_id: map (the world frame).
std_msgs/Header header

geometry_msgs/Point position      # [m]
geometry_msgs/Vector3 velocity    # [m/s] feed-forward
geometry_msgs/Vector3 acceleration  # [m/s^2] feed-forward
float64 yaw_rad                   # heading about world z [rad]
