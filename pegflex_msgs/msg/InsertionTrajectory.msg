# A planned insertion: poses of the gripper (origin on the clamp line) in frame cell.

std_msgs/Header header            # frame_id "cell"
string object_id
PlanarPose start                  # P0: the object's tip level, standing off in front of the hole
PlanarPose end                    # P1: the object inserted to depth, directly in front of the hole
ControlPoint control_point        # cp of the rational Bezier curve
PlanarPose[] poses                # samples of P(t), poses[0] == start, poses[-1] == end
builtin_interfaces/Duration[] time_from_start   # one per pose, strictly increasing from 0
