#!/usr/bin/env python3
"""Forward kinematics by pybullet (an independent reader of the same URDF): the world pose of the
URDF frame of every link of a model loaded with a fixed base at the origin, for joint values
given by name. Usage: pybullet_fk.py URDF JSON   where JSON maps joint names to values (rad/m).
Prints {"model/link": [x, y, z, qw, qx, qy, qz], ...} with the data path's models found by a
relative name (e.g. kuka_iiwa/model.urdf) through pybullet_data."""
import json
import os
import sys

import pybullet as p
import pybullet_data

urdf, values = sys.argv[1], json.loads(sys.argv[2])
if not os.path.isfile(urdf):
    urdf = os.path.join(pybullet_data.getDataPath(), urdf)
p.connect(p.DIRECT)
body = p.loadURDF(urdf, basePosition=[0, 0, 0], baseOrientation=[0, 0, 0, 1], useFixedBase=True)
names = {}
for j in range(p.getNumJoints(body)):
    info = p.getJointInfo(body, j)
    names[info[1].decode()] = j
for name, v in values.items():
    if name not in names:
        print(f"no joint {name!r} in {urdf}", file=sys.stderr)
        sys.exit(2)
    p.resetJointState(body, names[name], v)
out = {}
for name, j in names.items():
    s = p.getLinkState(body, j, computeForwardKinematics=True)
    link = p.getJointInfo(body, j)[12].decode()
    (x, y, z), (qx, qy, qz, qw) = s[4], s[5]
    out[link] = [x, y, z, qw, qx, qy, qz]
print(json.dumps(out))
