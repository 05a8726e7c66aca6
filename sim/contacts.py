"""The MuJoCo cell's contact checks: pad forces, grip lock, TCP force, robot-hand contacts, clearance.

What the pads feel (``GripState``), the grip lock (the pads' static friction as a weld), the force a
wrist sensor would read, robot-hand contact events and the minimum clearance, and when the person
lets go or pulls the object back.

``ContactMonitor`` is a part of ``sim.world.World`` (its base class): these methods read and
write the world's model and data and its trial measurements (``hand_contact_events``,
``min_clearance_m``, ``max_tilt_deg``); the world's step loop calls ``_check_contacts`` and
``_check_clearance`` every few physics steps. Methods named ``*_locked`` and the checks run with
``World.lock`` held; ``tcp_contact_force_n`` takes it.

Sets ``MUJOCO_GL`` before ``mujoco`` is imported, as ``sim.world`` does (see there).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import logging  # noqa: E402
import math  # noqa: E402
import threading  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from sim.config import SimConfig  # noqa: E402
from sim.mjcf import PAD_HALF_M, quat_from_R  # noqa: E402
from sim.objects import ObjectSpec  # noqa: E402
from sim.person import Person  # noqa: E402

log = logging.getLogger(__name__)

# Pads pressing with at least this fraction of the grip force have clamped the object: the grip
# lock (static friction) engages, and a person's hold can feel the arm pull.
CLAMP_FRACTION = 0.75
# A new minimum robot-hand clearance below this (m) goes into the log, with the two geoms.
CLEARANCE_NOTE_M = 0.01
# mj_geomDistance looks no farther than this (m).
CLEARANCE_MAX_M = 1.0


@dataclass
class GripState:
    """What the fingers feel: pad contact and normal force on the object (N), per side."""

    touch_l: bool
    touch_r: bool
    force_l_n: float
    force_r_n: float
    width_m: float

    @property
    def min_force_n(self) -> float:
        return min(self.force_l_n, self.force_r_n)


class ContactMonitor:
    """The contact, grip and clearance checks of ``sim.world.World`` (its base class).

    Declares the world's attributes these methods use; ``World.__init__`` and
    ``World._index_model`` set them, ``World.reset_trial`` resets the trial's measurements.
    """

    cfg: SimConfig
    spec: ObjectSpec
    model: mujoco.MjModel
    data: mujoco.MjData
    lock: threading.Lock
    person: Person
    stroke_m: float
    geom_names: list[str]
    robot_geoms: NDArray[np.int64]
    hand_geoms: NDArray[np.int64]
    # The trial's measurements.
    hand_contact_events: int
    min_clearance_m: float
    min_clearance_where: tuple[float, str, str]
    max_tilt_deg: float
    _finger_goal: float
    _gripped: bool
    _grip_prev: tuple[float, NDArray[np.float64]] | None
    _released: bool
    _held_since: float | None
    _hand_pairs: set[tuple[int, int]]
    # Model indices and per-geom masks (``World._index_model``), scratch buffers.
    _pad: tuple[int, int]
    _is_robot: NDArray[np.bool_]
    _is_hand: NDArray[np.bool_]
    _is_obj: NDArray[np.bool_]
    _is_robot_or_obj: NDArray[np.bool_]
    _obj_body: int
    _obj_dadr: int
    _tcp_site: int
    _weld: int
    _grip_weld: int
    _flange_body: int
    _fing_qadr: NDArray[np.int64]
    _f6: NDArray[np.float64]
    _fromto: NDArray[np.float64]

    def _contact_pairs(self) -> NDArray[np.int64]:
        n = self.data.ncon
        if n == 0:
            return np.zeros((0, 2), np.int64)
        return np.asarray(self.data.contact.geom[:n], dtype=np.int64)

    def _grip_locked(self) -> GripState:
        pairs = self._contact_pairs()
        forces = [0.0, 0.0]
        touch = [False, False]
        if pairs.shape[0]:
            for side, pad in enumerate(self._pad):
                hit = np.nonzero(((pairs[:, 0] == pad) & self._is_obj[pairs[:, 1]])
                                 | ((pairs[:, 1] == pad) & self._is_obj[pairs[:, 0]]))[0]
                for i in hit:
                    touch[side] = True
                    mujoco.mj_contactForce(self.model, self.data, int(i), self._f6)
                    forces[side] += abs(float(self._f6[0]))
        if self._gripped:
            # Held by static friction (the grip lock): the stalled fingers squeeze with the set force;
            # the pad contacts' own forces jitter while the weld shares the object with them.
            f = self.cfg.grip_force_n
            return GripState(True, True, max(forces[0], f), max(forces[1], f), self._width_locked())
        return GripState(touch[0], touch[1], forces[0], forces[1], self._width_locked())

    def _weld_force_locked(self) -> float:
        """Force (N) the person's hold (the weld) exerts on the object now: its translational rows."""
        d = self.data
        rows = np.flatnonzero((d.efc_type[:d.nefc] == int(mujoco.mjtConstraint.mjCNSTR_EQUALITY))
                              & (d.efc_id[:d.nefc] == self._weld))
        if rows.size < 3:
            return 0.0
        return float(np.linalg.norm(d.efc_force[rows[:3]]))

    def _width_locked(self) -> float:
        q = self.data.qpos[self._fing_qadr]
        return float(max(0.0, self.stroke_m - q[0] - q[1]))

    def _set_grip_lock(self, on: bool) -> None:
        """Static friction of the pads as a weld of the object to the flange at its current pose."""
        m, d = self.model, self.data
        if on:
            R1 = d.xmat[self._flange_body].reshape(3, 3)
            p1 = d.xpos[self._flange_body]
            R2 = d.xmat[self._obj_body].reshape(3, 3)
            p2 = d.xpos[self._obj_body]
            # eq_data of a weld: anchor (3), body2's pose in body1's frame (pos 3, quat 4), torquescale.
            m.eq_data[self._grip_weld, 0:3] = 0.0
            m.eq_data[self._grip_weld, 3:6] = R1.T @ (p2 - p1)
            m.eq_data[self._grip_weld, 6:10] = quat_from_R(R1.T @ R2)
            m.eq_data[self._grip_weld, 10] = 1.0
        if on != self._gripped:
            log.debug("grip lock %s at t=%.3f", "on" if on else "off", float(d.time))
        d.eq_active[self._grip_weld] = 1 if on else 0
        self._gripped = on

    def _update_grip_lock(self, grip: GripState) -> None:
        """Pads pressing with (nearly) the full grip force hold the object by static friction.

        MuJoCo gives a box pad on a curved object one contact point, about which the object creeps
        and turns under its own weight (~1 cm/s with a filled cup at 40 N, measured), which a real
        pad's contact patch does not do. So while both pads press with at least CLAMP_FRACTION of the
        grip force the object is welded to the gripper, and the weld lets go as Coulomb friction would:
        when the load the grasp must carry (the object's weight and inertia and what the table or
        anything else pushes on it) exceeds mu * (the pads' normal force), or its torque about the
        pads exceeds that times the pad's half width, or the gripper opens. The weld's own constraint
        force is not that load: it shares the object with the pad contacts, and the solver splits
        the two arbitrarily.
        """
        d = self.data
        closing = self._finger_goal > 0.0
        v = d.qvel[self._obj_dadr:self._obj_dadr + 3].copy()
        t = float(d.time)
        prev = self._grip_prev
        self._grip_prev = (t, v)
        if not self._gripped:
            if closing and grip.touch_l and grip.touch_r and grip.min_force_n >= CLAMP_FRACTION * self.cfg.grip_force_n:
                self._set_grip_lock(True)
            return
        # The stalled 2F-85 squeezes with its set force; the contact forces of the welded object
        # jitter (the weld and the pads share it), so the nominal force is the normal force here.
        normal_n = 2.0 * self.cfg.grip_force_n
        a = (v - prev[1]) / (t - prev[0]) if prev is not None and t > prev[0] else np.zeros(3)
        mass = float(self.model.body_subtreemass[self._obj_body])
        load = mass * (a - self.model.opt.gravity) + self._external_force_locked()
        lever = d.xipos[self._obj_body] - d.site_xpos[self._tcp_site]
        f_n = float(np.linalg.norm(load))
        tau_nm = float(np.linalg.norm(np.cross(lever, mass * (a - self.model.opt.gravity))))
        mu = self.cfg.finger_friction
        if not closing or f_n > mu * normal_n or tau_nm > mu * normal_n * PAD_HALF_M[1]:
            log.debug("grip lock lets go: load %.1f N, %.3f N m on %.1f N of pad force (%s)", f_n, tau_nm, normal_n,
                      "closing" if closing else "opening")
            self._set_grip_lock(False)

    def _contact_force_locked(self, on: NDArray[np.bool_],
                              ignore: NDArray[np.bool_] | None = None) -> NDArray[np.float64]:
        """Sum (N, world frame) of the contact forces on the geoms in ``on`` from the geoms not in
        it (and, with ``ignore``, not in that either). Call with ``lock`` held."""
        m, d = self.model, self.data
        total = np.zeros(3)
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if on[g1] == on[g2] or (ignore is not None and ignore[g2 if on[g1] else g1]):
                continue
            mujoco.mj_contactForce(m, d, i, self._f6)
            f_world = c.frame.reshape(3, 3).T @ self._f6[:3]  # the force geom1 exerts on geom2
            total += f_world if on[g2] else -f_world
        return total

    def _external_force_locked(self) -> NDArray[np.float64]:
        """Sum (N, world frame) of the contact forces on the object from anything but the robot."""
        return self._contact_force_locked(self._is_obj, ignore=self._is_robot)

    def tcp_contact_force_n(self) -> NDArray[np.float64]:
        """The force (N, base frame) the surroundings exert on the gripper and the object it holds.

        What a tared wrist force sensor (or the UR's TCP force estimate) reads: contacts on robot
        geoms from anything that is not the robot, plus, while the pads hold the object, the
        contacts on the object from anything but the robot (the table under a set-down cup).
        """
        with self.lock:
            held = self._gripped
            if not held:
                grip = self._grip_locked()
                held = grip.touch_l and grip.touch_r
            return self._contact_force_locked(self._is_robot_or_obj if held else self._is_robot)

    def _check_contacts(self, t: float) -> None:
        d = self.data
        self._update_grip_lock(self._grip_locked())
        pairs = self._contact_pairs()
        # Robot-hand contact events: a geom pair that starts touching.
        now: set[tuple[int, int]] = set()
        if pairs.shape[0]:
            rh = (self._is_robot[pairs[:, 0]] & self._is_hand[pairs[:, 1]]) | (self._is_hand[pairs[:, 0]] & self._is_robot[pairs[:, 1]])
            for g1, g2 in pairs[rh]:
                now.add((min(int(g1), int(g2)), max(int(g1), int(g2))))
        new = now - self._hand_pairs
        if new:
            self.hand_contact_events += len(new)
            log.info("robot-hand contact: %s", ", ".join(f"{self.geom_names[a]}/{self.geom_names[b]}" for a, b in sorted(new)))
        self._hand_pairs = now
        if now:
            self.min_clearance_m = 0.0
        # The person: stops swaying when touched; lets go when held for long enough.
        person = self.person
        if not self._released:
            grip = self._grip_locked()
            if (grip.touch_l or grip.touch_r) and person.t_touched is None:
                person.t_touched = t
            held = grip.touch_l and grip.touch_r and grip.min_force_n >= self.cfg.release_force_n
            if held:
                if self._held_since is None:
                    self._held_since = t
                # A person yields at once to a pull: holding on against the arm's retract would
                # tear the object out of the fingers (the weld is far stronger than a hand).
                # Only once the fingers clamp at (nearly) full force: the pads' first push while
                # they close is not a pull, and letting go then leaves the object loose in them.
                clamped = grip.min_force_n >= CLAMP_FRACTION * self.cfg.grip_force_n
                pulled = clamped and self._weld_force_locked() >= self.cfg.release_pull_n
                if pulled or t - self._held_since >= self.cfg.release_delay_s:
                    d.eq_active[self._weld] = 0
                    person.release(t)
                    self._released = True
                    log.info("the person let go (grip %.1f / %.1f N%s)", grip.force_l_n, grip.force_r_n,
                             ", pulled" if pulled else "")
            else:
                self._held_since = None
            if (person.plan.style == "withdraw" and person.t_withdraw is None and person.arrived(t)
                    and np.linalg.norm(d.site_xpos[self._tcp_site] - self._object_centre_locked()) < self.cfg.withdraw_trigger_m):
                person.t_withdraw = t
                log.info("the person pulls the object back")
        else:
            zz = float(d.xmat[self._obj_body][8])
            self.max_tilt_deg = max(self.max_tilt_deg, math.degrees(math.acos(max(-1.0, min(1.0, zz)))))

    def _check_clearance(self) -> None:
        m, d = self.model, self.data
        r, h = self.robot_geoms, self.hand_geoms
        cr, ch = d.geom_xpos[r], d.geom_xpos[h]
        lb = (np.linalg.norm(cr[:, None, :] - ch[None, :, :], axis=2) - m.geom_rbound[r][:, None] - m.geom_rbound[h][None, :])
        order = np.argsort(lb, axis=None)
        best = self.min_clearance_m
        flat = lb.ravel()
        for k in order[:12]:
            if flat[k] >= best:
                break
            i, j = divmod(int(k), h.size)
            dist = max(0.0, float(mujoco.mj_geomDistance(m, d, int(r[i]), int(h[j]), CLEARANCE_MAX_M, self._fromto)))
            if dist < best:
                best = dist
                self.min_clearance_where = (float(d.time), self.geom_names[int(r[i])], self.geom_names[int(h[j])])
        if best < self.min_clearance_m and best < CLEARANCE_NOTE_M:
            t_sim, robot_geom, hand_geom = self.min_clearance_where
            log.info("robot-hand clearance %.1f mm (%s to %s, sim time %.2f s)", best * 1000.0, robot_geom, hand_geom, t_sim)
        self.min_clearance_m = best

    def _object_centre_locked(self) -> NDArray[np.float64]:
        d = self.data
        R = d.xmat[self._obj_body].reshape(3, 3)
        return d.xpos[self._obj_body] + R @ np.array(self.spec.centre_m)
