# SPDX-License-Identifier: Apache-2.0
"""The robot of a replay: named by the configuration, or found in the bag.

``robot: auto`` (the default) looks at the bag:

1. ``/robot_description`` (``std_msgs/String``, the URDF robot_state_publisher publishes,
   transient local, so recorders store it once near the start): the model is built from that
   URDF. Its base is floating when ``floating_base`` says so, or (``floating_base: auto``)
   when the bag carries the base pose the replay reads -- the odometry topic, or a ``/tf``
   transform from the odometry frame to the URDF's root link.
2. Else a bundled robot config (``config/robots/*.yaml``) whose joints are all in the bag's
   joint states, the one with most joints (ties: the first name in alphabetical order; the
   others are listed in the note).
3. Else :class:`~.core.ReplayInputError` listing the bag's joints and the bundled robots.

The ``model:`` section of the configuration (springs, actuators, armature) is applied to
the model in every case. :func:`scan_bag` reads only the start of the bag for this.
"""

from dataclasses import dataclass, field
from pathlib import Path
import xml.etree.ElementTree as ET

__all__ = ['BagScan', 'RobotChoice', 'bundled_robots', 'resolve_robot', 'scan_bag',
           'urdf_root_link']

STRING = 'std_msgs/msg/String'
JOINT_STATE = 'sensor_msgs/msg/JointState'
TF_MESSAGE = 'tf2_msgs/msg/TFMessage'
#: transforms read from the start of /tf to find the base transform
SCAN_TF_MESSAGES = 200
#: messages read at most when the bag has no summary listing its topics
SCAN_MESSAGES = 5000


class RobotNotFound(ValueError):
    """No robot could be chosen for the bag (the text lists the bag's joints and the robots)."""


@dataclass
class BagScan:
    """What the start of a bag says about its robot."""

    description: str | None = None   # the first /robot_description (URDF XML)
    joint_names: list | None = None  # the names of the first joint state
    tf_pairs: set = field(default_factory=set)  # (parent, child) of the first transforms
    topics: dict = field(default_factory=dict)


@dataclass
class RobotChoice:
    """Where the replay's robot came from.

    ``source`` (config | robot_description | joint_names | predictor), ``name`` and a
    one-line ``note``.
    """

    source: str
    name: str
    note: str


def _strip(frame):
    return frame[1:] if frame.startswith('/') else frame


def scan_bag(source, topics):
    """Read the start of ``source`` (a :class:`~.reader.BagSource`) for :class:`BagScan`.

    ``topics``: the replay's topic mapping (``joint_states``, ``tf``, ``robot_description``).
    Stops as soon as everything present in the bag has been seen.
    """
    scan = BagScan()
    known = source.topics
    js, tf, desc = topics['joint_states'], topics['tf'], topics['robot_description']
    want_desc = known is None or desc in known
    want_tf = known is None or tf in known
    n_tf = 0
    for n, (topic, msgtype, _, msg) in enumerate(source.messages([js, tf, desc])):
        if topic == desc and msgtype == STRING and scan.description is None:
            scan.description = str(msg.data)
        elif topic == js and msgtype == JOINT_STATE and scan.joint_names is None:
            scan.joint_names = list(msg.name)
        elif topic == tf and msgtype == TF_MESSAGE and n_tf < SCAN_TF_MESSAGES:
            n_tf += 1
            for tr in msg.transforms:
                scan.tf_pairs.add((_strip(tr.header.frame_id), _strip(tr.child_frame_id)))
        done = (scan.joint_names is not None
                and (scan.description is not None or not want_desc)
                and (n_tf >= SCAN_TF_MESSAGES or not want_tf))
        if done or (known is None and n >= SCAN_MESSAGES):
            break
    scan.topics = dict(known if known is not None else source.topics_seen)
    return scan


def urdf_root_link(urdf_xml):
    """Return the root link of a URDF (the link that is no joint's child), or None."""
    try:
        root = ET.fromstring(urdf_xml)
    except ET.ParseError:
        return None
    links = [e.get('name') for e in root.iter('link')]
    children = {c.get('link') for j in root.iter('joint') for c in j.iter('child')}
    roots = [name for name in links if name not in children]
    return roots[0] if len(roots) == 1 else None


def _urdf_name(urdf_xml):
    try:
        return ET.fromstring(urdf_xml).get('name') or 'robot_description'
    except ET.ParseError:
        return 'robot_description'


def bundled_robots():
    """``{name: (joint names, floating base)}`` of the bundled robot configs."""
    from dynamic_predictor.model import RobotModel
    from dynamic_predictor.model.robot_model import config_dir

    out = {}
    for p in sorted(config_dir().glob('*.yaml')):
        try:
            m = RobotModel.from_config(p.stem)
        except Exception:  # a config that does not load here cannot be chosen
            continue
        out[p.stem] = (list(m.joint_names), m.floating_base)
    return out


def _floating_from_bag(config, scan, root_link):
    """Decide ``floating_base: auto`` for a URDF: does the bag carry the base pose."""
    fb = config.floating_base
    if isinstance(fb, bool):
        return fb
    topics = config.topics
    if config.base_pose in ('auto', 'odom') and topics['odom'] in scan.topics:
        return True
    parent = config.tf_frames.get('parent', 'odom')
    child = config.tf_frames.get('child') or root_link
    return config.base_pose in ('auto', 'tf') and (parent, child) in scan.tf_pairs


def resolve_robot(config, source):
    """Return ``(RobotModel, RobotChoice)`` for ``config`` and the bag ``source``.

    Raises
    ------
    RobotNotFound
        ``robot: auto`` and neither a ``/robot_description`` nor a bundled robot whose
        joints are in the bag's joint states.
    """
    from dynamic_predictor.model import RobotModel

    from .config import load_robot

    from .reader import BagSource

    robot = str(config.robot)
    if robot != 'auto':
        return load_robot(config), RobotChoice('config', robot, f'robot {robot} (configured)')
    # (a source of its own: the replay streams ``source`` from its start afterwards)
    scan = scan_bag(BagSource(source.path), config.topics)
    if scan.description is not None:
        root = urdf_root_link(scan.description)
        floating = _floating_from_bag(config, scan, root)
        name = _urdf_name(scan.description)
        model = RobotModel.from_urdf(scan.description, floating_base=floating, name=name)
        _apply_model_section(model, config)
        base = 'floating base' if floating else 'fixed base'
        return model, RobotChoice('robot_description', name,
                                  f'robot {name} from {config.topics["robot_description"]} '
                                  f'({base}, root link {root})')
    names = scan.joint_names
    bundled = bundled_robots()
    listing = '; '.join(f'{k}: {v[0]}' for k, v in bundled.items())
    if names is None:
        raise RobotNotFound(
            f'robot: auto needs {config.topics["robot_description"]} or a joint state on '
            f'{config.topics["joint_states"]}; the bag has neither (topics: '
            f'{sorted(scan.topics)}); give --robot (bundled: {", ".join(bundled)})')
    have = set(names)
    fits = [(k, v) for k, v in bundled.items() if set(v[0]) <= have]
    if not fits:
        raise RobotNotFound(
            f'robot: auto: the bag has no {config.topics["robot_description"]} and no '
            f'bundled robot has these joints: the bag\'s joint states name {names}; bundled '
            f'robots: {listing}; give --robot NAME, a robot YAML or a URDF path')
    most = max(len(v[0]) for _, v in fits)
    best = [k for k, v in fits if len(v[0]) == most]
    name = best[0]
    others = f' (also matching: {", ".join(best[1:])})' if len(best) > 1 else ''
    model = load_robot(config.replace(robot=name))
    return model, RobotChoice('joint_names', name,
                              f'robot {name}: the bundled config whose joints the bag\'s '
                              f'joint states name{others}')


def _apply_model_section(model, config):
    extra = dict(config.model or {})
    unknown = sorted(set(extra) - {'springs', 'actuators', 'armature'})
    if unknown:
        raise ValueError(f'model: unknown keys {unknown}; known: actuators, armature, springs')
    model.apply_parameters(extra)


def read_controller_joints(path, controller):
    """Joints and command interface of ``controller`` in a ros2_control parameters YAML.

    The file is the controller manager's parameters file: ``<controller>: ros__parameters:
    {joints: [...], interface_name: effort}`` (forward_command_controller), the controller's
    type under ``controller_manager: ros__parameters: <controller>: {type: ...}``.
    Returns ``(joints, interface)``; the interface is ``interface_name``, else read from the
    type (``effort_controllers/...`` -> effort, ``position_controllers/...`` -> position,
    ``velocity_controllers/...`` -> velocity), else None.
    """
    import yaml

    data = yaml.safe_load(Path(path).read_text()) or {}
    if not isinstance(data, dict):
        raise ValueError(f'{path}: not a ros2_control parameters file (a mapping)')

    def params(node):
        node = data.get(node) or data.get('/' + node) or {}
        if not isinstance(node, dict):
            return {}
        return node.get('ros__parameters', node) or {}

    own = params(controller)
    if not own:  # (a '/**' wildcard section or a namespaced controller)
        for key, val in data.items():
            if key.rstrip('/').split('/')[-1] == controller and isinstance(val, dict):
                own = val.get('ros__parameters', val) or {}
    joints = own.get('joints')
    if not joints:
        known = [k for k in data if k != 'controller_manager']
        raise ValueError(f'{path}: no joints for controller {controller!r} (controllers in '
                         f'the file: {known})')
    interface = own.get('interface_name')
    if interface is None:
        ctype = str((params('controller_manager').get(controller) or {}).get('type', ''))
        for prefix in ('effort', 'position', 'velocity'):
            if ctype.startswith(prefix + '_controllers/'):
                interface = prefix
    return [str(j) for j in joints], interface
