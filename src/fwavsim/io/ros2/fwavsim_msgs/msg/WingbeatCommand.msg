# A low-level command for fwavsim's flapping-wing vehicle: the wingbeat of both wings
# (fwavsim.vehicle.kinematics.WingbeatCommand). Angles in rad, frequency in Hz.
# differential_* split a quantity between the wings: the left wing gets
# value + differential / 2, the right value - differential / 2.

# stamp: the control tick this command is for (sim time, as on /clock); frame_id unused.
std_msgs/Header header

float64 frequency_hz                 # wingbeat frequency [Hz]
float64 amplitude_rad                # stroke amplitude [rad]
float64 differential_amplitude_rad   # left minus right amplitude [rad]; > 0 rolls right
float64 bias_rad                     # mean stroke angle [rad]; > 0 forward (nose-up moment)
float64 split_cycle                  # downstroke fraction of the cycle [0.3, 0.7]
float64 differential_split_cycle     # left minus right split cycle
float64 pitch_bias_rad               # wing pitch bias [rad]
float64 differential_pitch_bias_rad  # left minus right pitch bias [rad]
