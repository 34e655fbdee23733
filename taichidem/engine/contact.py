"""Contact laws as small pure Taichi functions (PFC linear model, docs/physics.md).

Owns: the normal spring-dashpot, the incremental shear spring with its Coulomb cap, and the
relative velocity of two rigid bodies at a contact point. Kernels in ``taichidem.engine.step`` only
gather inputs and scatter results; everything physical about one contact is here.
"""
import taichi as ti


@ti.func
def cross2(a, b):
    """z-component of a x b for 2-vectors."""
    return a[0] * b[1] - a[1] * b[0]


@ti.func
def spin_velocity(omega, r):
    """Velocity omega x r of a point at offset r [m] on a body turning at omega [rad/s]."""
    return ti.Vector([-omega * r[1], omega * r[0]])


@ti.func
def normal_force(overlap, closing_speed, kn, cn):
    """Normal force magnitude [N] pushing the two sides apart: Fn = kn*overlap + cn*closing speed.
    The dashpot part may pull near separation (PFC linear dashpot, full mode), which is what makes
    the restitution e = exp(-pi zeta / sqrt(1 - zeta^2)) exact."""
    return kn * overlap + cn * closing_speed


@ti.func
def damped_normal(overlap, rate, kn, c, meff, dt):
    """Normal force of a damped contact over one step (docs/physics.md, "Restitution"):
    returns (touching, force [N], elastic part [N]). overlap [m] at this step, rate [m/s] its
    closing speed, c the dashpot [N s/m], meff the reduced mass [kg/m].

    The step's kick stands for the interval dt around it. Where the contact begins or ends
    inside that interval (|overlap| < |rate| dt / 2, the overlap changing linearly), the spring
    and the dashpot act only over the part in contact: the spring's impulse is the integral of
    kn x overlap over it, the dashpot's c x rate times its fraction f. The dashpot is implicit in
    the velocity (c over 1 + f c dt / (2 meff): the rate at the middle of the step, not the half
    step behind). Both make the rebound second order in dt; explicit and lagging, e was first
    order and depended on where the contact began within a step (the 8.9 % / -25 % errors
    at e = 0.5 / 0.1 of the default step)."""
    ar = ti.abs(rate)
    half = 0.5 * ar * dt
    touching = overlap > -half
    fn, fs = 0.0, 0.0
    if touching:
        frac = 1.0
        fs = kn * overlap
        if overlap < half:
            frac = (overlap + half) / (ar * dt)
            fs = kn * (overlap + half) * (overlap + half) / (2.0 * ar * dt)
        fn = (fs + c * rate * frac) / (1.0 + 0.5 * c * dt * frac / meff)
    return touching, fn, fs


@ti.func
def with_sign_of(x, s):
    """x * sign(s) (x >= 0; 0 where s is 0) as a selection: the same value as the product,
    without the two comparisons, conversions and multiplication ``ti.math.sign`` costs where
    fast math is off."""
    return ti.select(s > 0.0, x, ti.select(s < 0.0, -x, 0.0))


@ti.func
def shear_force(spring_old, tangential_speed, dt, ks, mu, fn_spring, cs, viscous: ti.template()):
    """Incremental shear spring with Coulomb cap.

    spring_old: shear spring force from the previous step [N] along the tangent; tangential_speed:
    speed of the other side's contact point relative to this side along the tangent [m/s].
    Returns (new spring force, total shear force including the dashpot cs, which exists only
    when ``viscous``). The cap is mu*Fn with Fn the elastic normal force; while sliding the
    dashpot is off (PFC)."""
    spring = spring_old + ks * tangential_speed * dt
    cap = mu * ti.max(fn_spring, 0.0)
    total = spring
    if ti.static(viscous):
        total = spring + cs * tangential_speed
    if ti.abs(spring) >= cap:
        spring = with_sign_of(cap, spring)
        total = spring
    elif ti.static(viscous):
        if ti.abs(total) > cap:
            total = with_sign_of(cap, total)
    return spring, total


@ti.func
def wall_shear(spring_old, n, vrel, dt, prop, fn_spring, zs, mass, viscous: ti.template()):
    """The shear spring of a disc on a wall (box or segment; the wall has no give, so the
    dashpot uses the disc's mass): n the normal from the wall to the disc, vrel the wall's
    velocity relative to the disc's at the contact point, prop (kn, ks, mu, ...). Returns (new
    spring force, the shear force vector on the disc, its component along the tangent
    perp(-n))."""
    t = ti.Vector([n[1], -n[0]])
    cs = 0.0
    if ti.static(viscous):
        cs = dashpot(zs, mass, prop[1])
    spring, ftot = shear_force(spring_old, vrel.dot(t), dt, prop[1], prop[2], fn_spring, cs, viscous)
    return spring, ftot * t, ftot


@ti.func
def dashpot(zeta, mass_eff, k):
    """Dashpot coefficient [N s/m] for critical damping ratio zeta: c = 2 zeta sqrt(m_eff k)."""
    return 2.0 * zeta * ti.sqrt(mass_eff * k)


@ti.func
def wall_contact(overlap, n, ri, vwall, vi, r_c, wi, mass, prop, spring_old, dt, zs,
                 viscous: ti.template(), shear: ti.template(), rotation: ti.template()):
    """The contact law of a disc on a wall, box or segment (docs/physics.md, "Contacts"): the
    wall's kn, ks, mu, zeta_n in series / min with the disc's (``prop``), the wall rigid (the
    dashpots use the disc's mass). overlap [m] (> the gate where ``viscous``), n the unit normal
    from the wall to the disc centre, ri the disc radius, vwall the wall's velocity at the contact
    point, vi and wi the disc's body velocity and spin, r_c the contact point relative to the
    body centre (read only with ``rotation``), spring_old the contact's shear spring [N].
    Returns (acts: whether the contact acts this step, fn: the normal force [N] along n, fs: the
    shear force vector on the disc [N], torque: its moment about the disc centre [N m], the new
    shear spring [N]; 0 when the contact does not act)."""
    fn_spring = prop[0] * overlap
    fn = fn_spring
    acts = True  # without damping the overlap test of the caller is the contact
    fs = ti.Vector([0.0, 0.0])
    torque = 0.0
    spring = 0.0
    if ti.static(viscous or shear):
        a = ri - 0.5 * overlap
        vrel = vwall - vi
        if ti.static(rotation):
            vrel -= spin_velocity(wi, r_c)
        if ti.static(viscous):
            acts, fn, fn_spring = damped_normal(overlap, vrel.dot(n), prop[0], dashpot(prop[3], mass, prop[0]),
                                                mass, dt)
        if ti.static(shear):
            if acts:
                spring, fs, ftot = wall_shear(spring_old, n, vrel, dt, prop, fn_spring, zs, mass, viscous)
                torque = a * ftot
    return acts, fn, fs, torque, spring


@ti.func
def rolling_moment(moment_old, rolling_rate, dt, kr, cap, cr):
    """The rolling resistance of a contact (PFC's rrlinear, Ai et al.'s type C elastic-plastic
    spring-dashpot; docs/physics.md, "Rolling resistance"): the rolling spring's moment [N m]
    turns by -k_r x the relative rolling rotation (rolling_rate = omega_i - omega_j [rad/s])
    over dt, capped at ``cap`` = mu_r R_eff F_n; the dashpot cr [N m s/rad] adds -cr x
    rolling_rate while the spring is below its cap (off while the moment is fully mobilised,
    as the shear dashpot while sliding). Returns (new spring moment, total moment on side i);
    side j feels minus it. A cap of 0 gives moments of size 0: no rolling resistance."""
    spring = moment_old - kr * rolling_rate * dt
    total = spring
    if ti.abs(spring) >= cap:
        spring = with_sign_of(cap, spring)
        total = spring
    else:
        total = spring - cr * rolling_rate
        if ti.abs(total) > cap:
            total = with_sign_of(cap, total)
    return spring, total


@ti.func
def rolling_constants(rp, ks, reff, inertia):
    """k_r [N m/rad] and the rolling dashpot c_r [N m s/rad] of a contact: rp = (mu_r, k_r
    given or 0, eta_r) of its materials, ks its shear stiffness, reff its R_eff [m], inertia its
    effective moment of inertia about the contact [kg m^2] (Ai et al.: 1 / I_r = sum over its
    sides of 1 / (I + m r^2)). k_r = k_s R_eff^2 where not given; c_r = 2 eta_r sqrt(I_r k_r)."""
    kr = rp[1]
    if kr <= 0.0:
        kr = ks * reff * reff
    cr = 0.0
    if rp[2] > 0.0:
        cr = 2.0 * rp[2] * ti.sqrt(inertia * kr)
    return kr, cr


@ti.func
def servo_velocity(gain, error, stiffness, dt_servo, damping, vmax):
    """The PFC servo law of a wall in contact: v = gain / (K dt_servo + C) x error [m/s], capped
    at +-vmax (``taichidem.protocol.servo`` has it in numpy; C = 0 without viscous contacts)."""
    v = gain / (stiffness * dt_servo + damping) * error
    return ti.min(vmax, ti.max(-vmax, v))


@ti.func
def servo_phase(phase, error, target):
    """A servo's phase after an update with force error ``error`` on its ``target`` force: 0
    none seen yet, +-1 the sign of the errors so far (it is closing on its target), 2 it has
    crossed its target once or come within 0.5 % of it (it is holding it). Only a holding servo
    at its speed cap is one that cannot follow; closing in at the cap is what the cap is for."""
    sign = 1
    if error <= 0.0:
        sign = -1
    out = phase
    if phase != 2:
        out = sign
        if phase == -sign or ti.abs(error) <= 0.005 * ti.abs(target):
            out = 2
    return out


@ti.func
def servo_dashpot(prop, mass, dt):
    """How much a disc's damped wall contact (prop = kn, ks, mu, zeta_n) answers a change of the
    wall's speed at once [N s/m]: its dashpot c = 2 zeta_n sqrt(m kn) through the implicit step
    of ``damped_normal``, c / (1 + c dt / (2 m)). A servo that leaves this out overshoots
    every step by C / (K dt) of its correction (docs/physics.md, "Walls, servo and the biaxial test")."""
    c = dashpot(prop[3], mass, prop[0])
    return c / (1.0 + 0.5 * c * dt / mass)


@ti.func
def material_of(s: ti.template(), i):
    """Disc i's material (0 in a scene of one material, whose slot keeps no per-disc material)."""
    m = 0
    if ti.static(s.multi_material):
        m = s.disc_material[i]
    return m
