# Acknowledgement of a robot command. command: "trajectory", "gripper" or "stop".
# command_seq: the sequence number from the command sample's attachment.
# state: "accepted", "rejected", "succeeded" or "aborted"; reason says why.
std_msgs/Header header
string command
uint64 command_seq
string state
string reason
