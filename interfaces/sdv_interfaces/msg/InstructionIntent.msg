# instruction/intent: what the passenger said that is not a route (latched): stop, wait,
# resume (go on) or cancel, numbered, with the instruction in force it was said about, so
# a node that hears it late or twice does not act on it again or on another instruction.
std_msgs/Header header
string intent        # stop, wait, resume, cancel
uint32 seq           # counts up per intent; a repeated or older one is ignored
string instruction   # the instruction in force when it was said; empty: none was
