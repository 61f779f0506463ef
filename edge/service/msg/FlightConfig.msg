# The daemon's config file, verbatim, and the sha256 of its UTF-8 bytes (hex).
std_msgs/Header header
string text
string sha256
