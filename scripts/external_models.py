r"""Strip external MJCF models a user would bring to what `pneuseal fit` needs, from your own copy.

The models are not vendored; get them from their sources (docs/MULTIJOINT.md, "Models nobody
here wrote", gives the commits and licences), then:

    python scripts/external_models.py ur5e \
        PATH/mujoco_menagerie/universal_robots_ur5e/ur5e.xml -o ur5e_arm.xml
    python scripts/external_models.py myoelbow PATH/myo_sim/elbow/assets -o myoelbow_arm.xml
    python scripts/external_models.py menagerie \
        PATH/mujoco_menagerie/franka_emika_panda/panda_nohand.xml \
        --joint joint2 --joint joint4 --joint joint6 -o panda_arm.xml

``ur5e``: the six-joint arm of MuJoCo Menagerie (BSD-3-Clause). Meshes and mesh geoms are
dropped (the bodies carry explicit inertials, so the dynamics do not change), the keyframe is
dropped (its size no longer matches once a unit is added) and so is the position servo of the
joint that will be made pneumatic (``--joint``, default ``elbow_joint``); the other five
servos stay and hold their joints.

``menagerie``: the same for any Menagerie arm, here the Franka Panda without its hand (Apache-2.0),
the servos of every ``--joint`` removed (they become pneumatic), the others kept.

``myoelbow``: the skeletal elbow of MyoSuite's myo_sim (Apache-2.0),
``myoelbow_1dof0muscles_body.xml`` plus the joint defaults of ``myoelbow_assets.xml``: the
fixed humerus and the forearm-hand on ``r_elbow_flex`` with their inertials, the joint's
axis, range, damping and armature; meshes, muscle sites, wrapping geoms and the torque
motor are dropped (the exoskeleton replaces the muscles of a relaxed arm).
"""

import argparse
import sys
import xml.etree.ElementTree as ET
from pathlib import Path


def strip_menagerie(path, joint="elbow_joint"):
    """MJCF text of a Menagerie-style model without meshes, keyframes and the actuators of
    ``joint`` (a name or a list of names)."""
    joints = {joint} if isinstance(joint, str) else set(joint)
    root = ET.parse(path).getroot()
    for parent in list(root.iter()):
        for child in list(parent):
            if (
                child.tag == "mesh"
                or (child.tag == "geom" and "mesh" in child.attrib)
                or child.tag == "keyframe"
                or (parent.tag == "actuator" and child.get("joint") in joints)
            ):
                parent.remove(child)
    compiler = root.find("compiler")
    if compiler is not None:
        compiler.attrib.pop("meshdir", None)
    return ET.tostring(root, encoding="unicode")


def strip_myoelbow(assets_dir):
    """MJCF text of the myo_sim elbow skeleton: fixed humerus, forearm-hand on r_elbow_flex."""
    folder = Path(assets_dir)
    body = ET.parse(folder / "myoelbow_1dof0muscles_body.xml").getroot()
    assets = ET.parse(folder / "myoelbow_assets.xml").getroot()
    jdef = assets.find(".//default[@class='myoElbow']/joint")
    out = ET.Element("mujoco", model="myoelbow")
    ET.SubElement(out, "compiler", angle="radian", inertiafromgeom="auto")
    world = ET.SubElement(out, "worldbody")

    def copy(src, parent):
        b = ET.SubElement(
            parent, "body", {k: v for k, v in src.attrib.items() if k != "childclass"}
        )
        for child in src:
            if child.tag == "inertial":
                ET.SubElement(b, "inertial", child.attrib)
            elif child.tag == "joint":
                attrs = {
                    **{k: v for k, v in jdef.attrib.items() if k != "stiffness"},
                    **child.attrib,
                }
                ET.SubElement(b, "joint", attrs)
            elif child.tag == "body":
                copy(child, b)
        return b

    base = body.find(".//body[@name='base']")
    copy(base, world)
    return ET.tostring(out, encoding="unicode")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("which", choices=("menagerie", "ur5e", "myoelbow"))
    p.add_argument("source", help="ur5e.xml, or the myo_sim elbow/assets folder")
    p.add_argument(
        "--joint",
        action="append",
        default=None,
        help="ur5e (or any Menagerie arm): joint whose servo is removed; repeatable "
        "(default elbow_joint)",
    )
    p.add_argument("-o", "--out", required=True)
    args = p.parse_args(argv)
    try:
        text = (
            strip_menagerie(args.source, args.joint or ["elbow_joint"])
            if args.which in ("menagerie", "ur5e")
            else strip_myoelbow(args.source)
        )
    except (OSError, ET.ParseError, AttributeError) as exc:
        print(f"external_models: cannot read {args.source}: {exc}", file=sys.stderr)
        return 2
    Path(args.out).write_text(text)
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
