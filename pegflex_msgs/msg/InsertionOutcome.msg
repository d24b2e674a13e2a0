# What happened when the cell inserted one object.

std_msgs/Header header
string object_id
bool success
float64 min_clearance             # [m] smallest distance between object and rim over the motion; 0 on contact, NaN if never measured
string failure_reason             # empty on success
ControlPoint control_point        # cp that was executed
float64[] features                # [-] the object's feature vector
