# A string with a header (CRTK state_command: enable, disable, home, unhome, ...).
std_msgs/Header header
string string
