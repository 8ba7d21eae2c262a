# CRTK operating state of a device (written from collaborative-robotics/crtk_msgs).
# state is one of DISABLED, ENABLED, PAUSED, FAULT.
std_msgs/Header header
string state
bool is_homed
bool is_busy
