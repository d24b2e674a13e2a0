# Progress of the cell for one object.

string STAGE_IDLE = "idle"
string STAGE_SCAN = "scan"
string STAGE_MODEL = "model"
string STAGE_FEATURES = "features"
string STAGE_PLAN = "plan"
string STAGE_GRASP = "grasp"
string STAGE_INSERT = "insert"
string STAGE_DONE = "done"
string STAGE_FAILED = "failed"

std_msgs/Header header
string object_id
string stage                      # idle | scan | model | features | plan | grasp | insert | done | failed
string message                    # human-readable detail, the reason on failure
