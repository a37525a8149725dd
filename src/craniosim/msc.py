"""The mass-spring chain (MSC) solver (paper section 3): an array API over a compiled kernel.

A lattice is ``N`` nodes (rest positions, mm) joined by ``M`` springs, each with a rest
length and its own material. A solve moves the *driven* nodes to their targets, keeps
the *constrained* nodes where they are, and propagates the deformation through the
spring graph as a wavefront::

    lat = make_lattice(V, springs, alpha=0.5, beta=3.0, d_max=0.3, s_max=0.3, c_max=0.3)
    res = solve(lat, driven, targets, constrained)   # res.positions, res.level, ...

Two laws: ``law="consistent"`` (the default) and ``law="paper"`` (the paper's literal rule,
kept bit for bit). They share the wavefront, the deformation-magnitude formula, the
limits and the correction sweeps; they differ in three rules, described after the
algorithm (section "The consistent law").

The algorithm
-------------
Node states: passive (``level == -1`` until reached), active (the current wavefront),
semi-active (the next wavefront), done (an earlier wavefront) and constrained
(``level == -2``). The driven nodes take their targets and form wavefront 0.

Step ``k`` (active set = the nodes of level ``k``):

1. Every passive node joined by a spring to an active node becomes semi-active (level
   ``k + 1``). Constrained nodes are never reached.
2. Each *active spring* A -> S (A active, S semi-active) proposes a position for S. With
   ``d`` the displacement of A and ``u = S0 - A0`` the rest spring vector, the rigid vector
   is ``u`` (the spring translated with A) and the super-elastic vector is
   ``v = S0 - (A0 + d) = u - d`` (S stays put). The orientation vector is
   ``w = alpha u + (1 - alpha) v = u - (1 - alpha) d``. With ``dr = |w| - rest``::

       def = d_max * rest * (1 - exp(-beta |dr| / rest))
       L   = rest + def  (dr > 0, stretch)   or   rest - def  (dr < 0, compression)
       L   = clip(L, rest (1 - c_max), rest (1 + s_max))

   and S is proposed at ``A + L w / |w|`` (along ``u`` if ``|w|`` vanishes).
   A constrained node C joined to S (``anchor=True``, the default) adds one more
   proposal: S stays at its rest position (the proposal of the spring C -> S with C
   unmoved).
3. S takes the **mean** of its proposals.
4. Correction sweeps: every spring of a semi-active node S whose other end is
   semi-active (a *semi-active spring*: both ends move, half the excess each) or already
   placed (active, done or constrained: only S moves, by the whole excess) and whose
   length lies outside ``[rest (1 - c_max), rest (1 + s_max)]`` is brought back to the
   nearest limit along its current direction. A node with several violating springs moves
   by the mean of their corrections. Sweeps repeat until no spring of the wavefront
   violates its limits or ``sweeps`` (default 100) sweeps have run. (The consistent law
   counts springs at a limit in the mean and ends the sweeps when they stall: rule 7.)
5. The semi-active nodes become the next active set; the old active ones are done.

It ends when a step reaches no passive node. Nodes never reached (cut off from every
driven node by constrained nodes) keep their rest positions and have ``level == -1``.

The consistent law, and every change against paper section 3
-------------------------------------------------------------
The paper's rule gives answers that belong to the mesh and the move size rather than to
the tissue: every active spring passes on the fraction ``alpha`` of a sideways move, so a
free chain pushed sideways passes on 0.19, 0.04, 0.002 for 1, 2, 4 springs (a free body
should move rigidly), a lattice refined at the same size moves less and less, and with
``beta d_max (1 - alpha) > 1`` (the default superficial tissue: 5 * 0.3 * 0.8 = 1.2) a
spring deforms by more than the change imposed on it, so the far node moves against the
push. On the tissue model the chin then follows a 6 mm setback by 0.24-0.45 of the bone
(clinically about 1:1) and the ratio changes with the move size and the number of layers.
The consistent law keeps the paper's algorithm (one wavefront pass, local rules, O(N + M))
and changes three rules (a fourth, for rotating drivers, applies when rotations are given,
a fifth and a sixth, for several bone segments, when their bodies are given, a
seventh, the correction sweeps' mean and end, always, and an eighth, the prisms' volume
limit, where the tissue's prisms are given: :func:`craniosim.engine.volume_limit`, which
every solve of a tissue model applies):

1. **No overshoot (§3.3).** The deformation is capped at the imposed change:
   ``def = min(d_max rest (1 - exp(-beta |dr| / rest)), |dr|)``. The new length then lies
   between the rest length and ``|w|``, so S lies between "rigid length along w" and the
   orientation point itself; it never moves against the push. Where ``d_max beta >= 1``
   a small move is followed exactly (``def = |dr|``), so small-move answers are linear in
   the move; the exponential saturates only at large strain.
2. **Rigidity per unit length, held by the fixed nodes (§3.2).** ``1 - alpha`` (the
   super-elastic share of the orientation vector) is read per unit of the *hold*
   distance: for the active spring A -> S of rest length ``r``,
   ``1 - alpha' = (1 - alpha) min(1, r / hold_S)``, where ``hold_S`` is the distance (mm,
   along the springs) from S to the nearest constrained node, found by a second wavefront
   from the constrained nodes before the solve (the shortest path's length, a
   label-correcting wave, :func:`_hold_wave`; inf where no constrained node is reached).
   It was the least ``hold + rest`` over a node's neighbours of the previous hop (the
   fewest hops' least length), which depends on how the tissue is cut: a column of 8 thin
   layers takes 8 hops to its bone, so on the phantom's 9-layer model the skin over the
   lower lip was held from 38.6 mm away along the skin where its column is 16.9 mm, and
   the lips region moved 0.3 mm more at 9 layers than at 3 (6 mm setback, surface mean,
   :func:`craniosim.landmarks.region_means`: 2.94 / 3.00 / 3.26 mm at 3 / 5 / 9 layers;
   with shortest paths 2.93 / 2.99 / 2.98, the elastic engine 3.10 / 3.05 / 3.01).
   Hence a free body (hold inf) moves rigidly whatever its material, ``alpha = 1`` moves
   1:1, and a chain composes: n springs of length ``r / n`` attenuate a move like one of
   length ``r`` (the product of ``1 - (1 - alpha) r_i / T_i`` converges to
   ``(T / T0)^(1 - alpha)`` as the chain is refined), so refining layers or triangles
   changes the answer little; tissue over a moved bone, far from fixed bone, follows it
   nearly 1:1, and the move fades toward fixed bone. **The held length** (a rigid region
   passes motion 1:1): ``r`` above is replaced by the length of the spring the holder
   holds, ``max(min(r, hold_A - hold_S), r min(1, own_S / hold_S))`` with ``own_S`` S's
   distance along the springs to the nearest driven node (of any body: one wave
   more), and the first term 0 where A is that bone itself: a spring that brings S toward
   the holder is held by as much as it does (along a chain toward the fixed node:
   ``r``, as before; the 1-D profile above is its limit), and tissue nearer its moved bone
   than anything that holds it is held only by its share ``own_S / hold_S``. Without it
   every spring of a column over a moved bone lost ``(1 - alpha) r / hold`` however far
   the holder, so a layer on bone moved rigidly never followed it: on the phantom's 6 mm
   BSSO setback the soft pogonion's column (10.7 mm, skull 50-56 mm away along the
   springs) passed on 0.948 at the middle node and 0.908 at the skin where the elastic
   engine gives 0.994 and 0.983 (vhf_head_ct.nrrd: 0.933 / 0.877 against 0.995 / 0.988);
   with it 0.994 / 0.985 (vhf 0.990 / 0.973). A 3 mm layer on a plate moved 10 / 30 mm
   from its fixed part: 0.77 / 0.91 before, 0.95 / 0.99 now (tested). Over fixed bone
   (``own_S >= hold_S``) nothing changes.
3. **Stiffness-weighted mean (§3.1, the combination rule).** A node reached by several
   springs takes the mean of their proposals weighted by the springs' stiffness ``1 /
   rest`` (springs in parallel), the "stay at rest" proposals of anchoring constrained
   neighbours (``anchor=True``) included, each weighted by ``1 / rest`` of its spring.

4. **The rigid vector turns with a rotating driver (§3.2), when rotations are given.**
   The paper's rigid vector is the spring translated with A ("a rigid movement without
   any rotation"), so tissue over a rotated bone (a mouth opening) keeps its rest
   orientation while the bone surface under it turns, and thin prisms whose rays meet
   the bone obliquely are sheared flat or inside out. With ``rotations=`` (the
   rotation vector of each driven node's bone; :meth:`craniosim.surgery.SurgerySetup.rotations`)
   the rigid vector is ``R_A u``: ``w = alpha' R_A u + (1 - alpha') (u - d)``, and S
   turns with the stiffness-weighted mean of ``alpha' omega_A`` over its active springs
   (anchors count with zero rotation), so the turn fades toward fixed bone as the move
   does. A free body turned rigidly then moves rigidly (tested); a translation
   (``rotations`` zero or None) and the paper's law are unchanged bit for bit.
   Measured (20 degree mouth opening, default models): inverted prisms 69 -> 55 on the
   phantom, 107 -> 92 on vhf_head_ct.nrrd.
5. **Bodies: every bone segment is a source, and holds the tissue over the others by as
   much as it moves less than that tissue (§3.1-3.2, when** ``groups`` **are given).**
   The paper drives the moved bone and fixes the bone that stays, so a segment is a hold
   (constrained, never reached) while still and a wavefront source (driven) once it
   moves: moving a still BSSO proximal segment by 0.001 mm changed the predicted skin by
   3.8 mm on the phantom (1.8 mm on vhf_head_ct.nrrd), a face that jumps under a
   planner's slider. With ``groups`` (the rigid body, e.g. the bone segment, of each
   driven node; a body that stays is driven to its rest positions,
   :func:`craniosim.engine.msc_boundary`) every body is a wavefront source whether it
   moves or not, so the wavefront's levels do not depend on the moves, and rule 2's hold
   is read per body: for the active spring A -> S of rest length ``r``,
   ``1 - alpha' = (1 - alpha) min(1, max_H r phi_H / hold_H)`` over the constrained
   nodes (``phi = 1``) and every body H but A's own (the body nearest to A along the
   springs), with ``hold_H`` the distance from S to H's nearest node (one hold wavefront
   per body, :func:`_group_holds`) and ``phi_H = max(0, 1 - |d_H| / |d_A|)`` how much
   less than A that node moves (:func:`_hold_share`). A body at rest holds like fixed
   bone (``phi = 1``: tissue over a moved segment fades toward the still segment beside
   it, as when that segment was constrained); a body that moves as far as the tissue or
   farther holds nothing (two segments moved alike act as one bone: splitting the
   mandible into three BSSO segments moved alike changes no bit of the answer, tested);
   every term is continuous in the moves, so the answer is. Without ``groups`` (one
   body) it is rule 2 bit for bit (``benchmarks/msc_snapshot.py``: 386 arrays
   identical). Measured with the default models (:mod:`craniosim.surgery` passes every
   segment but the skull as a body; ``craniosim validate``; the elastic engine as the
   reference): a segment moved by eps changes the skin by at most 1.4 eps (phantom,
   every segment but the skull of the 6 mm setback, the 4 mm Le Fort I and the
   bimaxillary plan; the skull, the fixed frame, still switches from constrained to
   driven); ratios inside their published ranges 15 and 13 of 25 on the phantom and vhf
   as before; mean skin distance to the elastic engine over the 11 standard plans
   0.608 -> 0.596 mm on the phantom, 0.615 -> 0.629 mm on vhf; prisms inverted outside
   the osteotomy (all plans) 49 -> 49 and 9 -> 10. It is worse at the genioplasty chin,
   whose soft pogonion lies over the still mandible and is now reached from it first:
   soft/hard pogonion 0.636 -> 0.550 on the phantom, 0.249 -> 0.006 on vhf (the elastic
   engine: 0.593; published 0.77-0.91). Readings measured and rejected: the bodies as
   sources held by the fixed nodes only (the same counts, but prisms inverted outside
   the osteotomy 9 -> 39 on vhf, twice the springs past their limits); a body holding by
   how differently it moves (``min(1, |d_H - d_B| / |d_A|)``: the maxilla then holds the
   chin in the bimaxillary plan, 14 and 12 ratios inside); the super-elastic vector
   keeping S with the holder (``u - (d_A - d_H)``: 13 and 12 inside, 0.74 and 0.73 mm
   from the elastic engine).
   *The hold by the nearest node, and the share of the surroundings (measured, not taken).*
   ``hold_H`` is the distance to H's *nearest* node, so it does not see how much of S's
   surroundings H is: deep tissue at a BSSO distal segment's rim as near to a thin
   proximal segment as to its own bone is held fully and lags, and the upper lip over an
   impacted maxilla, far along the springs from any still bone, is held little.
   ``benchmarks/hold_rules.py`` measures candidates that read ``hold_H`` instead from H's
   harmonic measure ``h_H`` on the spring graph (1 on H's nodes, 0 on all other bone, at a
   tissue node the ``1 / rest``-weighted mean of its neighbours; once per boundary pattern,
   one sparse LU) as the distance at which a 1-D bar from S's own bone would give H that
   share, ``own_S (1 - h_H) / h_H`` (``"harmonic"``; the other bodies only,
   ``"harmonic-bodies"``; relative to the own body's measure, ``own_S h_B / h_H``,
   ``"ratio-bodies"``). On a chain each is exactly the nearest node's distance, and the
   answer stays continuous in the moves (``tests/test_hold_rules.py``). Measured and not
   taken (worst plan and 6 mm setback, MSC vs the elastic engine,
   skin mean / p90 mm, folds outside the osteotomy, springs past their limits, the
   impaction's stomion; phantom then vhf_head_ct.nrrd): nearest 0.903 / 2.26, 0.509 /
   1.26, 13, 0, 0.76 and 0.985 / 3.06, 0.588 / 1.80, 0, 0, 0.67; ``"harmonic"`` 1.07 /
   2.84, 0.620 / 1.61, 10, 3, 0.83 and 1.08 / 3.33, 0.653 / 1.99, 3, 0, 0.73 (2 fewer
   ratios inside on the phantom); ``"harmonic-bodies"`` 0.940 / 2.34, 0.536 / 1.30, 10,
   3 and 0.998 / 3.01, 0.600 / 1.83, 1, 0; ``"ratio-bodies"`` 0.904 / 2.31, 0.508 / 1.25,
   11, 3 and 0.997 / 3.07, 0.600 / 1.84, 1, 0 (stomion 0.77 / 0.67). The spring graph's
   measure is not the continuum's: the harmonic blend of the bone moves on it is 0.754 /
   1.96 mm from the elastic engine in the setback (on the elastic engine's tetrahedra,
   with the isotropic scalar Laplacian, 0.462 / 1.19; as the holds, clipped to [0, 1]
   where that Laplacian breaks the maximum principle on the thin prisms, 0.473 / 1.16
   and 0.546 / 1.54 on vhf, 6 and 0-1 folds: not a measure on these meshes, and not
   available to the lattice). And no share of the surroundings gives the lip's hold: the
   scalar measures' blends carry the stomion 0.66-0.77:1, the elastic engine 0.46-0.50:1
   even at Poisson's ratio 0 (0.42 / 0.50 at the shipped 0.45), a hold of the vector
   problem. Nor can any hold reach 1 mm p90 at the BSSO: moving each skin node by the
   best share in [0, 1] of its bone's move, fitted to the elastic answer node by node,
   still leaves 0.441 / 1.18 mm in the 6 mm setback and 0.734 / 1.96 in the 10 mm one
   (vhf 0.438 / 1.13, 0.730 / 1.88; ``hold_rules.py --bound``): the elastic layer's move
   across the bone move is that large.

6. **The cut: tissue over a moved body near a still one takes on the still one's move
   along the layer (§3.1-3.2, when** ``groups`` **are given).** Within a wavefront
   nothing passes sideways between columns but the correction sweeps, so a column's
   answer is its own bone's: rule 5 fades the tissue over a moved segment toward a
   still one only through ``r / hold``, which is small near the bone, and on the
   phantom's 6 mm BSSO setback the skin over the distal segment 3-10 mm from the cut
   moved 2.5-2.7 mm where the elastic engine moves it 1.8-1.9 mm. Rule 6 gives that
   transition its width, the tissue's depth: for a semi-active node S over its own body
   B (the nearest) with depth ``z`` (the distance along the springs to the nearest bone,
   driven or constrained) and, for each other body H, ``x_H = hold_H - own_S`` (how much
   farther H's nearest node is than B's), H's share is
   ``lam_H = (2 / pi) atan(exp(-pi x_H / (2 W z)))``, the answer of a layer of
   thickness ``W z`` with a free surface over a step in an along-the-layer bone move (the
   strip solution of the antiplane problem, by reflection; 1/2 at the cut, decaying as
   ``exp(-pi x / (2 W z))``), with ``W = CUT_WIDTH = 2``, chosen by measurement against
   the elastic engine (6 mm setback, skin mean / p90 mm: phantom 0.519 / 1.321 at
   ``W = 1``, 0.514 / 1.298 at 2; vhf_head_ct.nrrd 0.593 / 1.845 at 2, 0.602 / 1.844 at 3).
   It is wider than the antiplane answer for the depth itself (``W = 1``): the graph
   distances and the 3-D, nearly incompressible elastic layer spread the transition more. The weights ``c_H = w_H / (1 + sum w)``,
   ``w = lam / (1 - lam)`` (two bodies: ``c = lam``) depend only on the holds, so they
   are kept with them. S's bone move then takes on ``e_S = sum_H c_H phi_H t(d_H - d_B)``:
   ``d_B``, ``d_H`` the moves of B's and H's nodes nearest to S, ``phi_H = max(0, 1 -
   |d_H| / |d_B|)`` as in rule 5 (only a body that moves less than S's own pulls it back,
   and the answer stays continuous in the moves), ``t(.)`` the part across S's column
   (perpendicular to the rest vector from B's nearest node to S): a push along the column
   (a genioplasty's advancement at the soft pogonion) is carried through the layer, as
   rule 5 already has it. S keeps ``f_S`` (the stiffness-weighted mean of ``alpha' f_A``
   over its active springs whose A has S's own body, 1 on the bone: its share of its bone
   move; an A on another body carries a share of that body's move, and counting it gave
   two submental skin nodes of vhf, reached first from a still segment, 2 mm forward in a
   6 mm setback where the elastic engine moves them 5 mm back), and once the
   wavefront has passed every placed node moves by ``f_S e_S`` (:func:`_cut_blend`), so
   in the linear range ``d_S = f_S (d_B + e_S)``, and §3.3's correction sweeps then run
   once more over the tissue (:func:`_settle`, at most :data:`SETTLE_SWEEPS` times the
   per-step cap ``sweeps``: it sweeps every tissue node at once, not one wavefront, so
   conflicting corrections take longer to agree; with the per-step cap of 100 the
   phantom's 6 mm setback ended with 3 springs 4.6e-9-6.3e-9 of their rest length past
   their limits and the 6 mm advancement with 4 up to 1.5e-6, the 3 springs
   ``craniosim demo`` warned about; at 3 times the cap both end with none, in 237 and
   272 sweeps over the solve instead of 224 and 202, the skin moving by at most 0.03 mm;
   measured, see ``benchmarks/choose_materials.py --diagnose``); the offsets never enter the proposals or
   the wavefront's own sweeps (carried up the columns, or corrected level by level, they
   compounded where the deformation saturates: a still BSSO segment moved by eps then
   changed the skin by 5.2 eps; now 2.3 eps, phantom 6 mm setback). Still
   O(N + M): one pass over the weights per new pattern, a few loads per node per solve.
   Bodies moved alike give ``e = 0`` and change no bit (tested), one body is rule 2 bit for
   bit. The tissue over the still segment is left as rule 5 has it: there the elastic
   engine moves the skin (0.4-0.8 mm 10-40 mm from the cut on the phantom) mostly
   *across* the setback (cos -0.57 with it), the bulge of a nearly incompressible layer
   that a blend of bone moves cannot give; a symmetric blend (the still side taking on
   ``lam`` of the moved one) was measured and rejected (phantom 6 mm setback 0.59 / 1.49 mm
   from the elastic engine at ``W = 1``, 0.67 / 1.57 at 2; the genioplasty 0.74 / 1.65), as
   were the blend of the whole move, along the column too (the genioplasty's soft/hard
   pogonion 0.815 -> 0.585 on the phantom, 0.796 -> 0.546 on vhf, below the published
   0.77-0.91; the elastic engine 0.80 / 0.75), the half-plane profile
   (``1/2 - arccos(z / hold) / pi``: its 1/x tail moved the chin in a BSSO by 0.06 of the
   bone move, 17 of 25 ratios inside on the phantom) and rule 6 without rule 5's hold by
   other bodies (0.60 / 1.39 mm). Measured (``craniosim validate``'s 11 standard plans,
   the elastic engine as the reference, skin mean / p90 mm, before -> after): the 6 mm
   setback 0.572 / 1.572 -> 0.515 / 1.298 on the phantom, 0.648 / 2.028 -> 0.593 / 1.845
   on vhf; the worst plan (10 mm advancement; vhf 10 mm setback) 1.006 / 2.796 -> 0.911 /
   2.308 and 1.084 / 3.352 -> 0.993 / 3.078; every BSSO and the bimaxillary plan nearer,
   the Le Fort I plans within 0.02 mm, the genioplasty farther (0.643 / 1.642 -> 0.683 /
   1.757, vhf 0.429 / 1.544 -> 0.479 / 1.900: its chin segment is small, so most of its
   skin lies within the transition, and there MSC already moves the chin less than the
   elastic engine); the same ratios inside their published ranges (20 and 18 of 25),
   forehead <= 0.001 mm and nose <= 0.29 mm in the 6 mm setback as before; after that
   setback prisms inverted outside the osteotomy 17 -> 14 on the phantom (vhf 0 -> 0),
   springs past their limits 3 -> 3 (vhf 0 -> 0); the chin and lip landmarks' spread over 3/5/9 layers and
   10k/20k/40k skin triangles (``benchmarks/msc_law_study.py``, measured with the offsets
   carried up the columns, within 0.005 mm of these answers on the standard plans'
   means) unchanged at 0.05-0.17 mm. Cost: the weights, one numpy pass per new pattern
   (0.4 ms on the phantom), and a solve with bodies takes 1.5x the time without rule 6
   (phantom 6 mm setback 0.92 ms against 0.61 ms, a new pattern 2.7 against 1.8 ms;
   interleaved medians of 31, load 2-3; most of it :func:`_settle`'s first sweep over
   every tissue node); one body pays nothing (rule 6 is compiled only into the
   several-body kernels).

7. **Correction sweeps that converge (§3.3): a spring at its limit counts in the mean,
   and the sweeps end when they stall.** The paper's node moves by the mean of the
   corrections of its *violating* springs. A corrected spring lands exactly on its
   limit and so drops out of the next sweep's mean; where two limits cannot both hold,
   the node is then moved by the whole correction of the other spring, back and forth:
   alternating projections onto two disjoint limit spheres, period 2, and the answer is
   the cap's parity. Measured with the consistent law before this rule: on the moon
   example (:mod:`craniosim.bench.lattices`) 4 steps of the closing front ran to the cap
   of 100 (400 of its 450 sweeps); in three of them a node between a constrained node and
   a node of the previous level alternated (phases 0.07-0.23 mm apart; the limits of
   the step's springs cannot be met: a least-squares placement of the step's nodes, the
   others fixed, leaves 0.06-0.16 mm past them), in the fourth 14 springs, all past their
   limits in every sweep, crept 5e-5 mm a sweep (infeasible too: the least squares
   leave 0.20 mm); caps 100 and 101 gave positions 0.23 mm apart. ``figure7`` alternated
   in its third step (2 nodes, 0.2 mm), the phantom's 6 mm setback ran one step to the
   cap (caps 100 / 101 / 300: 0.026 mm apart), vhf_head_ct.nrrd's 20 degree mouth
   opening 0.84 mm apart (84 / 82 / 29 springs left past their limits). The smallest
   case is three collinear nodes, constrained - S - driven, pulled 0.4 mm farther
   apart than the springs reach: S alternates between 1.3 and 1.7 mm (tested). Rule 7:
   a spring at one of its limits (within the tolerance) counts in S's mean with a zero
   correction, so a corrected spring keeps its vote: where the limits can be met the
   sweeps still end exactly on them, and where they cannot S settles where its springs
   share the shortfall (the chain: S at 1.5 mm, both 0.2 mm past; a fixed point is where
   a node's corrections balance, as where the paper's rule converges). The sweeps end where no spring violates, as before, or where a sweep
   would lower the squared excess of the step's violating springs by less than
   :data:`STALL` (0.1 %): limits that cannot all be met, or a front that creeps; and the
   cap per step is :data:`LAW_SWEEPS` (10000, a safety net; rule 6's settle 3 times it).
   Measured and not taken (caps 100 / 101 / 300, largest position difference, mm;
   ``figure7`` / moon / face / phantom 6 mm setback): the paper's rule 0.20 / 0.23 / 0 /
   0.026; under-relaxed Jacobi (half the mean) 9e-4 / 0.057 / 1e-5 (18 springs left at
   the cap of 100 on the face, where none were) / -; Gauss-Seidel in the wavefront's
   order 0.20 / 0.23 / 0 / -; the mean over every checked spring (Cimmino) 9e-4 / 0.058
   / 2e-5 (39 left) / -; halving a node's step when its correction reverses 9e-5 / 0.055
   / 0 / -; the paper's rule with the stopping rule 0 / 0.19 / 0 / 0.026 (an
   alternation's two phases need not have the same excess); the springs at a limit
   counted without the stopping rule 9e-5 / 0.044 / 0 / 5e-8 (the creep remains).
   Dividing by the violating springs at both ends (position-based dynamics' averaging)
   was not measured: the alternations are at a node whose springs' far ends are placed,
   which no weighting by the far end changes. With rule 7: 0 / 0 / 0 / 0 at the default
   cap (caps 10000 / 10001 / 30000 and :data:`SETTLE_SWEEPS` 3 / 4, bit for bit: also
   every standard plan of ``craniosim validate`` on the phantom and vhf_head_ct.nrrd and
   the 15 and 20 degree mouth openings); at a cap of 100 the 6 mm setback's slow step
   still reaches it (5e-8 mm), the 10 mm ones too (phantom setback 6e-3, advancement 0.64
   mm; vhf 3e-6 / 1.5e-4). Sweeps: moon 450 -> 189 (no step at a cap), face 91 -> 88,
   ``figure7`` 100 -> 3; the phantom's 6 mm setback 237 -> 252 (its slow step now ends
   by itself at 115), vhf's 20 degree opening 723 -> 1713 (springs left past their
   limits 84 -> 39; a step of its 15 degree opening takes 9835 sweeps, hence the cap).
   The stopping rule's share trades sweeps for the last springs of a creeping front
   (vhf, 20 degrees, :data:`STALL` 1e-3 / 1e-4 / 1e-5 / 0: 39 / 37 / 24 / 15 springs
   left, 1713 / 2592 / 3655 / 13439 sweeps; 15 is the sweeps' own fixed point). These
   counts are with the models' earlier hard limits (25-50 % stretch, 20-40 % compression
   by layer); with the limits set from the hyperelastic reference since 2026-12-17 16:00
   (:data:`craniosim.tissue.materials.HARD_STRETCH`), the 15 and 20 degree openings
   leave none past them on the phantom and vhf. The paper's law keeps the paper's rule and cap, bit for bit (``benchmarks/msc_snapshot.py``:
   every paper-law array identical).
   Measured against the module before rule 7 (same machine, default models): the
   validation table of ``craniosim validate`` is unchanged (MSC 20 / 25 ratios inside on
   the phantom, 18 / 25 on vhf_head_ct.nrrd; every ratio the same to 0.01), and so is
   MSC against the elastic engine (6 mm setback skin mean / p90: phantom 0.509 / 1.263
   mm, vhf 0.588 / 1.802; the worst plan 0.903 -> 0.906 / 2.262 and 0.985 / 3.057): the
   standard plans' steps mostly converge either way, and rule 7 moves a node by at most
   0.06 mm (mean <= 1e-4 mm) in every standard plan but the phantom's 10 mm advancement
   (at most 0.84 mm, mean 0.002 mm: there a step had stopped at the cap with 40 springs
   past their limits, now 34). The law study
   (``benchmarks/msc_law_study.py --laws consistent``) has the same displacements,
   spreads and ratios; prisms inverted in the 20 degree mouth opening (outside + inside
   the osteotomy) 32+7 -> 21+7 on the phantom (5 / 9 layers 371 -> 270, 809 -> 621;
   20k / 40k triangles 94 -> 77, 387 -> 354), vhf 20+4 -> 21+4 (5 / 9 layers 135 ->
   112, 179 -> 151); springs left past their limits on vhf 19+1 -> 3+0 at 15 degrees and
   79+5 -> 37+2 at 20 (the cap no longer cuts the sweeps short), but more where the
   limits cannot be met, the shortfall now shared (the phantom's 20 degrees, 130 pairs of
   bone nodes farther apart than the springs reach: 354+40 -> 455+52; its refined models
   alike); after the 6 mm setback none on the phantom's 20k / 40k triangle models (5 and
   9 before). Cost (``benchmarks/bench_kernel.py --old``, three runs, interleaved
   medians of 31, 2-core Xeon, load 2.8-4.6; noisy): the consistent law 0.84-0.87x on
   moon (fewer sweeps), 0.97-1.09x on face, 0.64-1.17x on moon10 / face10; over the
   one-pass baseline moon 1.50-1.51x (before 1.72-1.78x), face 1.44-1.50x (1.32-1.55x),
   moon10 1.42-1.89x, face10 1.09-1.41x (issue 15's 1.3x is still not met); 1.24-1.41x
   on the phantom's 6 mm setback without bodies (a slow step now runs to its end: 2076
   sweeps against 184 at the cap), 1.07-1.09x with its bodies as the engine solves it
   (0.93-0.98 -> 0.99-1.05 ms, 252 sweeps against 237; interleaved medians of 31 in one
   process, the old module with the same bodies: ``bench_kernel``'s ``phantom5`` column
   compares with the old module without bodies). Rule 6's settle with the paper's mean
   instead ran 30000 sweeps, to its cap, in the phantom's 10 mm advancement.

8. **A prism keeps a least volume (§3.3, where the tissue's prisms are given).** §3.3
   limits each spring's length, but a prism can turn inside out with every edge within
   its limits: within a wavefront nothing passes sideways between columns but the
   correction sweeps, so where neighbouring columns lag differently (a column 34-39 mm
   deep beside ones of 17-25 mm over the turning jaw of a 20 degree opening; columns at
   a BSSO's rim held by a thin still segment) their thin prisms are sheared through
   themselves. Measured before this rule (default models, ``craniosim validate``'s 11
   standard plans and the 15 and 20 degree openings): 49 prisms turned inside out away
   from the osteotomy on the phantom and 13 on vhf_head_ct.nrrd (the 20 degree opening 6
   and 1), where the hyperelastic reference keeps every prism above 0.33 and 0.47 of its
   rest volume. Rule 8 limits the volumes as §3.3 limits the lengths, after the solve
   (:func:`craniosim.engine.volume_limit`, compiled: ``tissue.kernels.volume_limit_kernel``):
   each correction sweep moves the free corners of every prism under
   :data:`craniosim.tissue.materials.HARD_VOLUME` (0.25) of its rest volume by the least
   move that restores it to first order (along the volume's gradient, as
   position-based dynamics projects a volume constraint), and every spring of a node the
   rule has moved back within its length limits (half to each free end, which then joins
   the moved nodes; held with the whole correction by the moved end alone, the sweeps
   alternated and left 2-8 springs past their limits on the 20k / 40k triangle models);
   each node takes the mean of its corrections (Jacobi, as the sweeps of §3.3); where the
   two limits do not agree within
   :data:`craniosim.engine.VOLUME_SWEEPS` sweeps the length limits alone are swept (they
   are the hard ones). A prism whose fixed corners lie on two bodies has no limit (the
   osteotomy may tear its bone face, which no placement of the tissue undoes). Every
   correction is zero at its limit and grows with the excess, so the answer stays
   continuous in the moves (``tests/test_outer.py``: a segment moved by eps changes the
   skin by at most 5 eps, as before); a solve with no prism under its limit is returned
   bit for bit. The kernel and this module's solve are untouched (the lattice knows no
   prisms): the snapshot of ``benchmarks/msc_snapshot.py`` is the same. Measured after
   it (same plans): no prism turned inside out away from the osteotomy on either model,
   84 of the phantom's 102 straddling ones and 98 of vhf's 100 left (their bone faces
   are torn), no spring beyond its limits (none before); the validation table the same
   to 0.01; the skin's distance from the physical answer over those plans (the elastic
   engine; the hyperelastic reference for the 20 degree opening) the same to 0.001 mm
   (the mean of the plans' means 0.686 on the phantom, 0.750 mm on vhf); the nodes it moves (up to 7.6
   mm, deep at a fold at the phantom's 10 mm setback's rim) nearer the elastic engine
   (the phantom's 6 mm setback: 1.77 -> 1.60 mm mean over them); under refinement
   (``benchmarks/msc_law_study.py``) no prism inside out away from the osteotomy in the 20
   degree opening on any of the ten models (before: phantom 3 / 5 / 9 layers and 20k / 40k
   triangles 6 / 13 / 20 / 17 / 20, vhf 1 / 2 / 0 / 36 / 38). Cost: 0.23-0.5 ms a solve
   where nothing is under its limit, up to 4.3 ms where it corrects
   (``benchmarks/bench_volume_limit.py``).

What it does not fix: the profile ``(T / T0)^(1 - alpha)`` is steep next to the fixed
nodes, so strain gathers in the springs that touch them (the moon example pulled 6.7 mm
leaves 23 of 9588 springs up to 14 % past their limits; the paper's rule none, because it
passes on little), and rule 8 corrects the prisms that turn over only after the
wavefront, locally: it does not give the wavefront the sideways coupling whose absence
lets them turn. At an osteotomy rule 6 gives the tissue over the moved segment its
transition, but the tissue over a still segment beside a moved one stays nearly still
where the elastic engine moves it, mostly across the bone move (phantom, 6 mm setback:
skin over the proximal segments 0.01-0.03 mm, elastic 0.74 mm mean), and MSC stays
farther than 0.5 mm mean / 1 mm p90 from the elastic engine in most plans (rule 6,
measured). Where and why, measured (``benchmarks/choose_materials.py --diagnose``; its
module notes have the numbers and the candidates measured and rejected): the gap grows
with the move in proportion (phantom BSSO setback 3 / 6 / 10 mm: 0.26 / 0.51 / 0.84 mm
mean), so it is a pattern, not saturation, and no material set of a 120-set grid lowers
the worst plan by more than 0.02 mm; half of it lies over the still bone next to the
moved one, where the elastic engine moves the skin 0.78 mm mean with both signs along
the bone move (mean +0.02 mm: the flow of a nearly incompressible layer, which no blend
of bone moves gives), and half over the moved bone, mostly across the elastic engine's
direction. The holds read the distance to the nearest node of a holder, not how much
of the tissue's surroundings it is: deep tissue at the moved segment's rim as near to a
small still segment as to its own bone is held fully (rule 5's share saturates at 1) and
lags where the elastic engine carries it along, and neighbouring columns that lag
differently turned thin prisms inside out (the phantom's 6 mm setback: 13 prisms, the
elastic engine none; rule 8 now keeps every one of them from turning); the upper lip, far along the springs from any still bone, follows
an impaction 0.76:1 where the elastic engine's lip, held by the still tissue round it,
follows 0.40:1. Materials keep their meaning, ranges and files (``alpha`` per unit of hold
distance, ``beta``, ``d_max``, ``s_max``, ``c_max`` as before). Measured with today's
default materials (``benchmarks/msc_law_study.py``, 6 mm mandibular setback, with rule
2's held length): the chin region follows the bone by 0.93-0.98 (paper law 0.24-0.58 on
the same models; 0.83-0.87 before the held length) at 3 and 10 mm alike, and changes by
at most 0.34 mm across 3/5/9 layers and 10k/20k/40k skin triangles (the soft pogonion
0.05 mm); the forehead moved by up to 0.35 mm with the materials then tuned for the
paper's rule. It is the default since the materials were chosen for it by measurement
(``benchmarks/choose_materials.py``, :mod:`craniosim.tissue.materials`): in a 6 mm BSSO
setback the forehead then moves at most 0.001 mm and the pronasale 0.005 mm, and 20 and
18 of the 25 ratios of ``craniosim validate`` fall inside their published ranges on the
phantom and vhf_head_ct.nrrd (the paper's rule with its materials: 1-5).

Choices the paper leaves open, and why
--------------------------------------
* **Material units.** ``alpha`` in [0, 1], ``beta`` > 0, and ``d_max``, ``s_max``,
  ``c_max`` are *fractions of the rest length* (``d_max = 0.3`` allows a 30 % deformation),
  as in :class:`craniosim.tissue.Material`; so one material behaves the same on short and
  long springs. ``c_max < 1`` keeps every length positive.
* **Order within a step.** There is none that matters: every proposal in step ``k`` reads
  only rest positions and the (final) positions of level-``k`` nodes, and the correction
  sweeps are Jacobi sweeps (all corrections computed from the same state, then applied).
  So the nodes of a wavefront are processed as a set.
* **Several proposals for one node: the mean** (paper law; the consistent law weights
  each by its spring's stiffness ``1 / rest``). It is symmetric, needs no extra material
  parameter, and reduces to the single proposal in a chain.
* **Numbering independence.** Each node's springs are stored (CSR adjacency, built once
  in :func:`make_lattice`) sorted by the *rest position* of the far node (then rest
  length), not by index, and every sum (proposals, corrections) is taken in that order.
  Wavefront levels are graph distances. Renumbering nodes and springs therefore gives
  bit-identical positions unless two nodes share a rest position (then the sums may
  differ in the last bit, far below 1e-9 mm).
* **Constrained nodes anchor their neighbours** (``anchor=True``). The paper lets a
  constrained node influence the tissue only through the length limits of its springs,
  so tissue on bone that stays still follows the moving bone wherever the limits allow:
  on the phantom a 6 mm mandibular setback then moves the forehead by 0.25 mm. Treating
  each constrained node as an active node with zero displacement for its semi-active
  neighbours (one "stay at rest" proposal in the mean) keeps the rule local and
  order-free and halves that (0.10 mm) while the chin and lips move as before.
  ``anchor=False`` is the paper's rule.
* **Springs into done or constrained nodes.** A node's level-``k`` neighbours drive it
  (active springs); a breadth-first wavefront never joins a level-``k + 1`` node to a
  done node of level ``< k``. Springs from a semi-active node to an active, done or
  constrained node are checked in the correction sweeps with the placed end fixed:
  constrained nodes are never repositioned, but the springs attached to them deform and
  respect their limits where the sweeps can achieve it. The paper checks only the
  semi-active springs; we also check the active springs, because the mean of several
  proposals can leave an individual active spring outside its limits.
* **Correction sweeps: at most 100** (``sweeps=``; the paper's law; the consistent law's
  rule 7 ends its own sweeps, :data:`LAW_SWEEPS`). A single violated spring is fixed
  exactly in one sweep; where corrections conflict the Jacobi mean converges slowly
  (the face and moon examples of :mod:`craniosim.bench.lattices` end with no violated spring
  after 69 and 219 sweeps over all their steps; a cap of 10 per step leaves a few
  springs 1-5 % past their limits). Sweeps after the
  first only revisit the nodes that moved and those of their wavefront neighbours whose
  spring to a moved node now violates its limits (any other node's correction is zero:
  its springs did not change and were within their limits), so they cost little. Where the limits cannot all hold (e.g. a pull longer than the lattice
  can stretch) the springs that still violate them after the solve, including springs
  between two driven or a driven and a constrained node that no sweep may move, are
  reported in ``MSCResult.violated`` rather than hidden. Limits are tested with a
  tolerance of ``1e-9`` times the rest length.
* **Rest lengths.** By default the geometric lengths of the rest positions, so the rest
  state is an equilibrium and a zero move changes nothing, bit for bit (the kernel works
  on displacements and ``w = u - (1 - alpha) d`` is exactly ``u`` when ``d = 0``). Given
  rest lengths within 1e-12 (relative) of the geometric ones are snapped to them; others
  make the rest state pre-stressed, and a zero move may then deform it.
* **Determinism.** The solve is stateless (always from the rest state), single-threaded
  and free of randomness: the same inputs give bit-identical results.

The kernel, step by step
------------------------
The compiled kernel (:func:`_propagate`) is written as the steps above, each a small
inlined helper named for the paper's rule: ``_orientation`` (§3.2, ``w``),
``_deformed_length`` (§3.3, ``def`` and the limits), ``_proposal`` (both together: where an
active spring puts S), ``_violates`` and ``_limit_correction`` (§3.3, the limit check and
the move back to the nearest limit). One wavefront step is: ``_place`` each semi-active
node (discovery of the next wavefront, the proposals, the mean), check its springs whose
far end is already placed (``_flag``), then ``_correct`` (the sweeps) starting from the
nodes that have a violating spring.

Node states are kept in one ``level`` array: a placed node holds its wavefront level,
a passive node ``PASSIVE`` (-1), a constrained one ``CONSTRAINED`` (-2), and a discovered
semi-active node that has not been placed yet ``WAITING`` (-3) until ``_place`` gives it
its level; so "is the far end placed?" is one test on ``level``.

Speed: a solve costs O(N + M) and runs on one core; it touches each spring a bounded
number of times (discovery, one proposal, one check, one more per sweep that reaches it).
None of the following changes a result bit (``benchmarks/msc_snapshot.py`` compares
every array of the examples, the phantom and vhf models with both laws):

* **One kernel per law.** ``law`` is a compile-time constant (:func:`_propagate_paper`,
  :func:`_propagate_consistent`); a runtime branch between the laws inside the
  proposal loop made the placement twice as slow. Rule 4 (rotations) is a third
  compiled kernel (:func:`_propagate_turning`, the consistent law with ``turn`` a
  compile-time constant), so a solve without ``rotations`` runs exactly the code it ran
  before rule 4 existed; so does one whose rotations are all zero (a translation plan
  solved as ``simulate`` solves it: 0.57 ms instead of 0.95 ms for the phantom's 6 mm
  setback, the same bits). Several bodies (rule 5) are a compile-time constant too
  (:data:`_BODIES`; :func:`_propagate_bodies`, :func:`_propagate_turning_bodies`): with
  the search over the bodies compiled into the one-body kernel, where it never runs,
  rule 2's held length had made its placement loop 2-2.8 times slower (face10 16.1 ms
  against 5.8 ms before the held length; now 8.2 ms, measured interleaved in one process
  against the kernel before the held length at 6.8 ms), and the several-body kernel
  sheds the one-body branch (phantom, 6 mm setback with its bodies, 0.60 ms against
  0.56 ms before the held length).
* **No zero-divisor tests** (``error_model="numpy"``; see the note above the kernel).
* **The first limit check folded into the placement**: a spring is tested once, when
  its second end is placed (its far end constrained, active, or placed earlier in the
  same step), and a node's test is skipped where it cannot fail. A spring S-T changes
  its length from its rest geometry by at most ``|d_S - d_T|``; while ``_place`` reads
  S's springs it keeps the box around the displacements of S's placed neighbours (zero
  for a constrained one), so ``|d_S - d_T|`` is at most the distance from ``d_S`` to the
  box's farthest corner, and when that is less than the room from every spring's rest
  geometry to its nearest limit (precomputed per node) no test could find a violation.
  The first sweep then starts from the nodes found, which equals sweeping the whole
  wavefront. (The bound used before, from the largest moves of the whole wavefront,
  left 2001 of the moon's 3198 nodes to be tested with the consistent law, 34 of them
  with a violated spring; the box leaves 93: the solve 0.81x the time, bit for bit the
  same results.)
* **Nothing reset that need not be**: the start resets only the levels; a displacement
  is written where its node is placed (driven and constrained nodes at the start, the
  others by :func:`_place`, the nodes never reached at the map-back), and no step reads
  one that is not placed (``benchmarks/msc_snapshot.py`` with every displacement array
  filled with NaN before the kernel: 436 arrays identical). Measured against zeroing them
  all at the start (``bench_kernel.py --old --old-groups --phantom``, two runs,
  interleaved medians of 41, load 2.7-3.0): the consistent law 0.95-0.98x on moon and
  face, 0.95x on moon10, 0.96-0.98x on face10, 0.97-1.00x on the phantom (with and
  without bodies); the paper law 0.89-0.98x. List marks (``stamp``) are ids from a counter
  kept with the workspace that only grows; the driven nodes are put in memory order by a
  scan of the levels (a sort where they are few; a branch-free scan measured no faster).
* **The consistent law's hold distances** depend only on the lattice, the constrained
  nodes and (rule 5) the driven nodes' bodies, not on the targets, so the last
  pattern's are kept on the lattice (an interactive drag, the frames of :func:`animate`
  and repeated plans on one model reuse them; a new pattern costs one more wavefront
  over the lattice per body and one from the constrained nodes, with one body too: rule
  2's held length reads the distance to the own bone). :func:`craniosim.engine.msc_boundary` sorts the driven nodes, so the pattern
  stays the same as a body starts to move. With one body the hold share is read as
  before rule 5 (one division); with several, each active spring reads the hold of
  every other body (a handful). Measured (``benchmarks/bench_kernel.py --phantom``,
  old = the kernel before rule 5, interleaved medians of 21, load 5.5-6.7): without
  ``groups`` 0.91-1.02x the old kernel on moon, face, face10 and the phantom; the
  phantom's 6 mm setback as the engine solves it (every segment but the skull a body)
  0.60 ms against 0.58 ms for the same sources without bodies (1.03x); a new pattern
  with bodies 1.6 ms (0.76 ms with one body).
* Only the positions and levels are mapped back to the user's node numbering in the
  kernel; ``MSCResult.displacement``, ``strain`` and ``violated`` are computed on first
  access. The call's fixed cost: the kernel's own arrays (C-contiguous int64 indices,
  float64 targets) are taken without conversion, the lattice's kernel arguments are one
  kept tuple (a solve of a 4-node lattice 15 -> 7 us); and the internal displacement
  array of a result that is gone is reused (:func:`_result_disp`; a result still held
  keeps its own), so a solve makes two new arrays (positions, levels), as the baseline
  makes one, instead of three: a new large array costs its page faults (moon10 / face10
  sizes: about 0.5 / 1.4 ms an (N, 3) array, against 0.04 / 0.1 ms reused).
* **Each moved node's springs read once per sweep**: once a sweep is applied, the pass
  over a moved node's springs that lists its neighbours to check gives its next
  correction too (:func:`_correct`); rule 2 with one body reads S's hold and own share
  once per node; one body's holds skip the nearest nodes and bodies that
  only several bodies read (:func:`_rule2_holds`); the skip test compares squares.
  Measured (``benchmarks/bench_kernel.py --old --phantom``, old = the module before them,
  interleaved medians of 51, 2-core Xeon, load 5.7-6.2): the paper's law 0.92-0.97x on
  moon, face and the phantom (0.98-1.01x on moon10, face10), the consistent law 0.88-0.94x,
  a new hold set 0.82-0.88x (moon10, face10: 0.97x, 0.89x); several bodies unchanged.
  Where the rest of a solve's time goes over the one-pass baseline (``--phases``, moon
  and face): the correction sweeps (the moon runs 219 sweeps with the paper's law, 450
  with the consistent one, several steps to the 100-sweep cap without a repeating
  state), the box kept for the skip test (about 0.1-0.2x the baseline; checking every
  node instead costs more), the first limit check, and about 5-10 us of Python and
  dispatch per call (input checks, result arrays and object, the 26 kernel arguments).
  Since then (below) the consistent law's own proposals cost 0.99-1.05x the baseline on
  moon and face, 1.1-1.2x on moon10 and face10 (``--floor``: the baseline with the
  consistent law's arithmetic, bit for bit the kernel's positions without checks and
  sweeps; 1.14-1.24x before the rigidities), so the checks, sweeps and bookkeeping,
  0.47-0.65x there, are what stands over issue 15's 1.3x. On moon 400 of the consistent
  law's 450 sweeps were four steps at the cap on the closing front (4-7 nodes each, no
  state repeated exactly): in three of them the Jacobi corrections alternated with period
  2 (the two phases 0.07-0.23 mm apart after 100 sweeps), in one they crept (6e-5 mm a
  sweep); rule 7 ends them (moon 189 sweeps, none at a cap). ``--phases``' ``wrapper`` is mostly cache
  state, not code: :func:`solve`'s result arrays are cold among the kernel runs that share theirs
  (the kernel alone with new output arrays each call: +2-11 us on moon, +28-130 us on
  moon10, against the same kernel reusing its arrays).
* **Rule 2's rigidity per half-edge** (one body): a spring's ``1 - alpha`` times its hold
  share depends on the holds and the rest length alone, so :func:`_rigidity` makes it once
  per boundary pattern, kept with the holds, and :func:`_place` reads it beside the rest
  length (no distances of the far end, no division per spring; the same operations on
  the same values, so the same bits). Measured against the module before it
  (``bench_kernel.py --old``, interleaved medians of 41, 2-core Xeon, load 1.5-1.7): the
  consistent law 0.93x on moon and face (1.78 -> 1.66x and 1.64 -> 1.52x the baseline);
  on moon10 and face10 no better than the paper law's unchanged control there (that
  array streams beside the rest lengths); several bodies unchanged (0.98-1.00x). A new
  boundary pattern pays the pass once (55 / 125 us on moon / face, about 3 ns a
  half-edge: the first solve of a pattern 1.04-1.13x), repaid from its second solve.
  **Read in visiting order** (:func:`_visit_rigidity`, kept with the holds by
  :func:`_visits`): the wavefront's order (wavefront 0 in memory order, then breadth
  first, each node's springs in CSR order) depends only on the lattice and the boundary
  pattern, so the rigidities of the active springs (0.29 of the half-edges on moon,
  0.27 on face10) are laid out once per pattern in the order :func:`_place` reads them
  and it reads the next one: one sequential stream instead of a random read per node
  beside the rest lengths (the same values, the same bits: ``benchmarks/msc_snapshot.py
  --vhf --rotations`` 436 arrays identical; a kernel given a sequence of another length
  refuses, code -6). In the one-pass floor (``bench_kernel.py``'s ``one_pass_consistent``)
  that read was 0.15-0.25x the baseline on moon10 and face10 (the material table's
  ``1 - alpha`` instead: 1.05-1.07x against 1.16-1.31x), the sequence 1.03-1.10x. A
  new pattern makes the rigidities of the active springs only, in the same pass.
  Measured with the call's fixed cost above (``bench_kernel.py --floor --old``, four
  runs, interleaved medians of 31, 2-core EPYC shared with other work, load 3.1-3.6:
  noisy): the consistent law 0.79-0.95x the module before on moon, 0.72-0.88x on face,
  0.86-0.97x on moon10, 0.63-0.92x on face10; over the one-pass baseline moon
  1.42-1.61x, face 1.43-1.60x, moon10 1.11-1.45x, face10 0.87-1.28x (the module before
  in the same runs 1.49-2.04x, 1.73-2.19x, 1.18-1.57x, 1.05-2.02x); the paper law
  0.80-1.16x (unchanged code: noise); a new pattern (``new set``, two runs) 1.00-1.05x
  on moon and moon10, 1.02-1.13x on face and face10 (the pass in wavefront order reads
  memory less in order than the pass over the half-edges did); the phantom's 6 mm
  setback 0.87x, with its bodies 0.97x (one run). Issue 15's 1.3x is met on moon10 and
  face10 in most runs, not on moon and face, where the law's own arithmetic
  (``--floor``) is already 1.21-1.54x the baseline in the same runs.
* **The placement's branch order** (:func:`_place`): a placed semi-active neighbour
  (level ``k + 1``) is tested right after the active ones, before the passive and
  constrained ones (the levels are exclusive: the same bits, ``benchmarks/msc_snapshot.py``
  436 arrays identical, the several-body plans included). Measured
  (``bench_kernel.py --old --phantom``, five runs, interleaved medians of 41, 2-core Xeon,
  load 2.9-5; noisy): the consistent law 0.97-1.00x on moon, 0.92-1.03x on face,
  0.96-1.23x on moon10 (one run 0.61x), 0.97-1.00x on face10, 0.98-1.06x on the phantom;
  the paper law 0.91-0.97x on moon, 0.98-1.00x on face, 0.96-0.98x on face10 (moon10
  0.74-1.40x: noise); the phantom's bodies in both modules (``--old-groups``, three runs)
  0.93-1.04x. Small, about the noise of one run.
  Where the consistent law stands against issue 15's 1.3x after it (moon / face / moon10 /
  face10; minima of 201 / 201 / 41 / 41 interleaved runs of the kernel alone, one module,
  load 1.7-5): the kernel without checks and sweeps 1.07 / 1.21 / 1.30 / 1.14x the baseline
  (the law's own arithmetic, ``--floor``, 0.99 / 1.02 / 1.05 / 1.03x; the box of the skip
  test 5-9 % of the placement, nearly all of it the semi-active neighbours placed earlier
  in the step; the levels' map-back 1-2 %), the first check +0.02 / +0.03 / 0 / 0, the
  sweeps +0.17 / +0.15 / +0.03 / +0.1 (noisy), the call (input checks, result arrays and object,
  dispatch) about +0.05; :func:`solve` in ``bench_kernel.py`` 1.45-1.52 / 1.45-1.56 /
  1.46-1.99 / 1.26-1.27x. The sweeps already visit only what is violated (an instrumented
  copy of the module: moon 189 sweeps in the 6 of its 34 steps with a violation, 617 node
  moves, 3.3 nodes a sweep, 37 nodes listed beyond the moved ones in all; face 88 sweeps,
  1127 moves; moon10 5 and 12; face10 56 and 3118): their number is rule 7's, and their
  cost the springs of the moved nodes, read once a sweep. Measured and not taken (the same
  bits; interleaved against the module with this change): the corrections computed
  branch-free (1.03-1.04x slower on moon and face); a table per step of each corrected
  node's rest vectors, limits and their squares (the sweeps 0.9x on face, 1.0x on moon,
  the placement 1-3 % slower from the code it adds); the box kept by branches instead of
  min/max, or its update for same-step neighbours made branch-free (1.0x).
* **Each active spring's constants in the visiting sequence** (one body, consistent law,
  with and without rule 4): the record of an active spring in the sequence of
  :func:`_visit_rigidity` holds, besides rule 2's rigidity, ``1 / rest`` (the weight of
  the mean), the limits ``rest (1 - c_max)``, ``rest (1 + s_max)``, ``beta / rest`` and
  ``d_max rest`` (:data:`_VISIT` values; :func:`_constants`), computed once per boundary
  pattern where the kernel computed them per spring and solve (two divisions, three
  products, a material row read), the same operations on the same values, so the same
  bits; and :func:`_place`, :func:`_flag` and :func:`_node_correction` read S's rest
  position (the checks also its displacement) once per node, not once per spring
  (``benchmarks/msc_snapshot.py --vhf --rotations``: 436 arrays identical). The sequence
  is 6 values per active spring instead of 1 (moon 0.27 MB, face10 5.3 MB per kept
  pattern). Measured (``bench_kernel.py --floor --old``, five runs, interleaved medians
  of 41-61, 2-core AMD EPYC shared with other work, load 2.1-2.8): the consistent law
  0.96-0.99x the module before on moon, 0.93-0.97x on face, 0.91-0.98x on moon10,
  0.93-0.96x on face10; over the one-pass baseline moon 1.33-1.40x (before 1.35-1.45x),
  face 1.31-1.37x (1.40-1.42x), moon10 1.23-1.30x (1.29-1.41x), face10 1.10-1.14x
  (1.15-1.22x); a new pattern (``new set``) 0.96-1.03x; the paper law (unchanged code
  but for the helpers' arguments) 0.89-1.02x. Issue 15's 1.3x is met on moon10 and
  face10, not on moon and face. There the law's own arithmetic is no longer what stands
  over it: ``bench_kernel.py``'s ``seq floor`` (the consistent law's one pass reading the
  sequence as the kernel does) is 0.97-1.02x / 0.99-1.04x / 0.93-0.99x / 0.90-0.92x the
  baseline in the same runs (``law floor``, reading the rigidities per half-edge at
  random, 1.04-1.39x / 1.26-1.36x / 1.24-1.40x / 1.15-1.18x: it overstates the law).
  What is left on moon and face (minima of 201 runs of the kernel interleaved with the
  baseline, load 2.1-2.5): the kernel without checks and sweeps 1.14-1.17x the baseline (the
  start's input checks and sort of the driven nodes, the box of the skip test, the
  levels' map-back, over the floor's 0.97-1.04x; the box alone 0.06-0.07x: the kernel
  with the box left out, its results unused there, 1.07 / 1.11x against 1.14 / 1.17x,
  minima of 301), the first check +0.00-0.02x, the sweeps
  +0.15x (face, 71 us) to +0.18x (moon, 41 us: 189 sweeps, 617 node moves, 66 ns a
  move), the call +0.01-0.03x (2-7 us: input checks, the hold key, the dispatch of 26
  arguments, the result object; a solve run right after another law's solve or the
  baseline finds its arrays colder, +8-15 us more). Measured and not taken (the same
  bits, interleaved): the record with the rigidity, ``1 / rest`` and ``beta / rest`` only (the divisions alone; the limits
  and ``d_max rest`` computed): no better than the module before (moon 1.425x against
  1.425x the baseline, face 1.405x against 1.401x, one run); a table of each half-edge's
  four squared limit bounds (``(hi + tol)^2``, ``(lo - tol)^2``, ``(hi - tol)^2``, ``(lo +
  tol)^2``, made once per lattice) read by the first check and the sweeps instead of
  their arithmetic: the sweeps 2.4x slower (moon 39 -> 93 us; 4 loads a spring from a
  table 4 times the rest lengths' size instead of about 10 operations).
* **The wavefront's plan, per boundary pattern** (one body, consistent law, translations,
  ``anchor=True``: the default solve): the wavefront's order and levels, which springs of
  each node are active, which neighbours its skip test's box reads (the active ones,
  those placed earlier in its own wavefront, a constrained one) and the weight sum of its
  stiffness-weighted mean (the active springs' ``1 / rest`` and the anchors', added in CSR
  order as :func:`_place` adds them) depend only on the lattice and the boundary pattern,
  not on the targets. :func:`_plan_wave` lays them out once per pattern (the traversal of
  :func:`_visit_rigidity`, the same records with each active spring's far node and rest
  length beside them; kept with the holds, :func:`_plan`), and
  :func:`_propagate_planned` places each node from its own list: no discovery and no scan
  of every half-edge's level per solve, the same proposals, box, first check and
  correction sweeps on the same values in the same order (nodes not placed yet keep
  ``PASSIVE``: only :func:`_place` told ``WAITING`` apart), so the same bits
  (``benchmarks/msc_snapshot.py --vhf --rotations``: 436 arrays identical, ``--nan-disp``
  343; ``tests/test_msc_plan.py``: the planned kernel against the discovering one). The
  other paths (the paper's law, rotations, several bodies, ``anchor=False``) keep their
  kernels. A plan of a lattice with ``N`` nodes and ``H`` half-edges reserves ``7 H + N``
  floats and ``5 N + 2 H + 7`` integers, about a third of it written (the active
  springs). Measured (``bench_kernel.py --floor --old``, six runs, interleaved medians of
  31, 2-core AMD EPYC shared with other work, load 4.2-4.3 in three, 0.4-0.9 in three):
  the consistent law over the one-pass baseline moon 1.12-1.20x (the module before, same
  runs, 1.35-1.40x), face 1.13-1.22x (1.37-1.47x), moon10 0.62-0.83x (1.12-1.62x), face10
  0.72-0.83x (1.04-1.14x): 0.83-0.86x / 0.77-0.86x / 0.43-0.69x / 0.64-0.78x the module
  before (the baseline discovers its wavefront every call; the solve now reads it); a
  new pattern (``new set``, the plan's pass instead of the visiting sequence's)
  0.96-1.04x / 0.96-1.03x / 0.91-1.12x / 0.92-0.96x the module before; the law's one pass
  (``seq floor``) 0.89-1.16x the baseline. Issue 15's 1.3x is met on every example
  lattice in these runs.

Everything that depends only on the lattice is built once by :func:`make_lattice`: an
internal node numbering along a Morton (Z-order) curve of the rest positions (a
wavefront then touches nearby memory; results are unchanged, see numbering
independence), the CSR adjacency with each half-edge's rest length, a table of the
distinct materials (so the kernel reads a small table instead of five arrays per
spring) and each node's room to its springs' limits. :meth:`Lattice.with_materials`
swaps materials without rebuilding the adjacency. ``benchmarks/bench_kernel.py`` times
:func:`solve` against a one-pass wavefront baseline on the same arrays (from the user's
boundary condition to the positions in the user's numbering: discovery, one proposal per
active spring, the mean, the map-back; nothing else) and, with ``--phases``, estimates
where the rest of the time goes.
"""

from __future__ import annotations

import time
import weakref
from dataclasses import dataclass, field, replace

import numpy as np
from numba import njit

from .errors import SolverError

__all__ = [
    "Lattice",
    "MSCResult",
    "make_lattice",
    "solve",
    "animate",
    "warmup",
    "spring_lengths",
]

#: Limits are tested with this tolerance, relative to the rest length.
LIMIT_TOL = 1e-9
#: Default maximum number of correction sweeps per wavefront step (the paper's law).
DEFAULT_SWEEPS = 100
#: Each law's default cap on the correction sweeps per wavefront step: the consistent
#: law's rule 7 ends its sweeps itself (the limits met, or the excess stalled), so its
#: cap is only a safety net, set where no measured case reaches it (module notes, rule 7).
LAW_SWEEPS = {"paper": DEFAULT_SWEEPS, "consistent": 10000}
#: Rule 7 (the consistent law): the correction sweeps end once a sweep would lower the
#: squared excess of the violating springs by less than this share (limits that cannot
#: all be met; module notes, rule 7).
STALL = 1e-3
#: Rule 6: the correction sweeps over the whole tissue once the offsets are added
#: (:func:`_settle`) run at most this many times the per-step cap (module notes, rule 6).
SETTLE_SWEEPS = 3
#: The propagation laws (see the module docstring): the paper's literal rule, and the
#: consistent one (deformation capped at the imposed change; rigidity per unit of the
#: distance to the fixed nodes; stiffness-weighted mean).
LAWS = ("paper", "consistent")
#: The default law: the consistent one, with the default materials chosen for it by
#: measurement (``benchmarks/choose_materials.py``; see :mod:`craniosim.tissue.materials`).
DEFAULT_LAW = "consistent"

# Columns of the material table ``Lattice._mtab`` (one row per distinct material).
_OMA, _BETA, _DMAX, _CLO, _SHI = range(5)
#: The one-body consistent kernel's visiting sequence (:func:`_visit_rigidity`): this many
#: values per active spring, in the order it reads them: rule 2's rigidity, the weight
#: ``1 / rest``, the limits ``lo``, ``hi``, ``beta / rest`` and ``d_max rest``.
_VISIT = 6

#: The kernel's law code of the consistent law with rule 4 (rotations); 0 and 1 are the
#: indices of :data:`LAWS`.
_TURNING = 2
#: Added to a kernel's law code where several bodies hold (rule 5): a compile-time constant
#: too, so the one-body kernels carry none of the search over the bodies (:func:`_hold_share`).
_BODIES = 4

# Node states in the kernel's ``level`` array: a placed node holds its wavefront level
# (>= 0; active, done or placed semi-active), the others one of these codes.
#: Passive: not reached (yet). Also the final level of a node never reached.
PASSIVE = -1
#: Constrained: never moves, never reached.
CONSTRAINED = -2
#: Semi-active, not yet placed: discovered by the wavefront, waiting for its proposals
#: (in the current step or the next); it takes its level when it is placed.
WAITING = -3


# --------------------------------------------------------------------------- kernel
#
# The kernel is written as the paper's steps: small inlined helpers for the rules of
# section 3.2-3.3 (orientation, deformation magnitude, limits, correction), and one loop
# per wavefront step that calls them. All arithmetic runs in a fixed order (see the
# module notes on numbering independence), so the helpers give bit-identical results
# whatever the processing order of the nodes within a step.
#
# Every kernel is compiled with ``error_model="numpy"``: numba then does not test each
# float division for a zero divisor (the default "python" model does, at the cost of a
# branch per division, about 20 % of the placement). No division in the kernel can have
# a zero divisor (rest lengths are > 0; |w| and current lengths are divided by only
# where they exceed 1e-12 rest; a semi-active node has at least one active spring; a
# correction is divided by its count only where it is > 0), and the results of the
# divisions are the same IEEE values either way.


@njit(cache=True, error_model="numpy", inline="always")
def _limits(mtab, mid, r):
    """§3.3 length limits of a spring of rest length ``r``: (lo, hi, lo - tol, hi + tol)."""
    lo = r * mtab[mid, _CLO]
    hi = r * mtab[mid, _SHI]
    tol = LIMIT_TOL * r
    return lo, hi, lo - tol, hi + tol


@njit(cache=True, error_model="numpy", inline="always")
def _constants(mtab, mid, r):
    """The constants of a spring of rest length ``r`` that a proposal reads: (``lo``, ``hi``,
    ``bor``, ``dmr``) = the §3.3 limits ``r (1 - c_max)``, ``r (1 + s_max)``, ``beta / r``
    and ``d_max r`` (:func:`_deformed_length`)."""
    return r * mtab[mid, _CLO], r * mtab[mid, _SHI], mtab[mid, _BETA] / r, mtab[mid, _DMAX] * r


@njit(cache=True, error_model="numpy", inline="always")
def _orientation(ux, uy, uz, dx, dy, dz, oma):
    """§3.2 orientation vector ``w = alpha u + (1 - alpha) v`` of an active spring A -> S.

    ``u = S0 - A0`` is the rigid vector (the spring translated with A), ``v = u - d`` the
    super-elastic one (S stays put) for A's displacement ``d``; so ``w = u - (1 - alpha) d``
    (``oma = 1 - alpha``), which is exactly ``u`` when ``d = 0``.
    """
    return ux - oma * dx, uy - oma * dy, uz - oma * dz


@njit(cache=True, error_model="numpy", inline="always")
def _deformed_length(wl, r, dmr, bor, lo, hi, capped):
    """§3.3 the new length of a spring whose orientation vector has length ``wl``.

    ``dr = |w| - rest``; ``def = d_max rest (1 - exp(-beta |dr| / rest))`` is added for a
    stretch (``dr > 0``) and subtracted for a compression, then the length is clipped to
    the hard limits ``[lo, hi]``. ``capped`` (the consistent law): ``def <= |dr|``, the
    spring never deforms by more than the change its orientation vector imposes. The
    spring's constants come computed: ``dmr = d_max * rest``, ``bor = beta / rest``
    (:func:`_constants`; the one-body consistent kernel reads them from its visiting
    sequence, :func:`_visit_rigidity`: the same operations on the same values, the same bits).
    """
    dr = wl - r
    de = dmr * (-np.expm1(-bor * abs(dr)))
    if capped and de > abs(dr):
        de = abs(dr)
    if dr > 0.0:
        ln = r + de
    elif dr < 0.0:
        ln = r - de
    else:
        ln = r
    if ln > hi:
        ln = hi
    if ln < lo:
        ln = lo
    return ln


@njit(cache=True, error_model="numpy", inline="always")
def _rotated(ux, uy, uz, rx, ry, rz):
    """The vector ``u`` turned by the rotation vector ``r`` (axis times angle, radians):
    Rodrigues' formula; ``u`` itself, bit for bit, when ``r`` is zero."""
    th = np.sqrt(rx * rx + ry * ry + rz * rz)
    if th == 0.0:
        return ux, uy, uz
    kx = rx / th
    ky = ry / th
    kz = rz / th
    c = np.cos(th)
    sn = np.sin(th)
    kd = (kx * ux + ky * uy + kz * uz) * (1.0 - c)
    return (ux * c + (ky * uz - kz * uy) * sn + kx * kd,
            uy * c + (kz * ux - kx * uz) * sn + ky * kd,
            uz * c + (kx * uy - ky * ux) * sn + kz * kd)


@njit(cache=True, error_model="numpy", inline="always")
def _proposal(rest, disp, sx, sy, sz, t, r, lo, hi, bor, dmr, oma, capped, turn, rot):
    """§3.2-3.3 the displacement of S proposed by the active spring from A = ``t``: S is
    placed at ``A + L w / |w|`` (along ``u`` where ``|w|`` vanishes); ``oma`` is the
    spring's ``1 - alpha`` (scaled by the hold in the consistent law). With ``turn`` (a
    compile-time constant: the consistent law with rotations; ``rot`` the (N, 3) rotation
    vectors) the rigid vector is the rest vector turned with A: ``w = (1 - oma) R_A u +
    oma (u - d)``; a zero rotation takes the translation's arithmetic, bit for bit.
    ``sx, sy, sz``: S's rest position (``rest[s]``, read once per node by the caller)."""
    ux = sx - rest[t, 0]
    uy = sy - rest[t, 1]
    uz = sz - rest[t, 2]
    dtx = disp[t, 0]
    dty = disp[t, 1]
    dtz = disp[t, 2]
    if turn and (rot[t, 0] != 0.0 or rot[t, 1] != 0.0 or rot[t, 2] != 0.0):
        qx, qy, qz = _rotated(ux, uy, uz, rot[t, 0], rot[t, 1], rot[t, 2])
        a = 1.0 - oma
        wx = a * qx + oma * (ux - dtx)
        wy = a * qy + oma * (uy - dty)
        wz = a * qz + oma * (uz - dtz)
        wl = np.sqrt(wx * wx + wy * wy + wz * wz)
        ln = _deformed_length(wl, r, dmr, bor, lo, hi, capped)
        if wl > 1e-12 * r:
            sc = ln / wl
            return dtx + (wx * sc - ux), dty + (wy * sc - uy), dtz + (wz * sc - uz)
        sc = ln / r
        return dtx + (qx * sc - ux), dty + (qy * sc - uy), dtz + (qz * sc - uz)
    wx, wy, wz = _orientation(ux, uy, uz, dtx, dty, dtz, oma)
    wl = np.sqrt(wx * wx + wy * wy + wz * wz)
    ln = _deformed_length(wl, r, dmr, bor, lo, hi, capped)
    if wl > 1e-12 * r:
        sc = ln / wl
        return dtx + (wx * sc - ux), dty + (wy * sc - uy), dtz + (wz * sc - uz)
    sc = ln / np.sqrt(ux * ux + uy * uy + uz * uz)
    return dtx + (ux * sc - ux), dty + (uy * sc - uy), dtz + (uz * sc - uz)


@njit(cache=True, error_model="numpy", inline="always")
def _spring_vector(rest, disp, sx, sy, sz, dx, dy, dz, t):
    """The current vector t -> s of a spring, ``u + (d_s - d_t)``, and the rest vector ``u``
    (``sx, sy, sz`` = ``rest[s]``, ``dx, dy, dz`` = ``d_s``: read once per node by the caller)."""
    ux = sx - rest[t, 0]
    uy = sy - rest[t, 1]
    uz = sz - rest[t, 2]
    ex = ux + (dx - disp[t, 0])
    ey = uy + (dy - disp[t, 1])
    ez = uz + (dz - disp[t, 2])
    return ex, ey, ez, ux, uy, uz


@njit(cache=True, error_model="numpy", inline="always")
def _violates(ex, ey, ez, r, mtab, mid):
    """§3.3 limit check: is the spring vector ``e`` outside ``[rest (1 - c_max), rest
    (1 + s_max)]`` (with the tolerance)? Squared tests: no square root when it is not."""
    _lo, _hi, loc, hic = _limits(mtab, mid, r)
    l2 = ex * ex + ey * ey + ez * ez
    return l2 > hic * hic or l2 < loc * loc


@njit(cache=True, error_model="numpy", inline="always")
def _limit_correction(ex, ey, ez, ux, uy, uz, r, mtab, mid, share):
    """§3.3 limit correction of a spring: the move of its end S that brings the spring back
    to the nearest limit along its current direction, times ``share`` (1/2 when both ends
    move), as (violated, cx, cy, cz, excess, at_limit): ``excess`` how far (mm, signed:
    > 0 past the upper limit) the spring lies beyond the nearest limit (0 within them),
    ``at_limit`` (rule 7) whether a spring within its limits lies at one of them, within
    the tolerance."""
    lo, hi, loc, hic = _limits(mtab, mid, r)
    l2 = ex * ex + ey * ey + ez * ez
    if l2 > hic * hic:
        ln = np.sqrt(l2)
        exc = ln - hi
    elif l2 < loc * loc:
        ln = np.sqrt(l2)
        exc = ln - lo
    else:
        tol = LIMIT_TOL * r
        return (False, 0.0, 0.0, 0.0, 0.0,
                l2 >= (hi - tol) * (hi - tol) or l2 <= (lo + tol) * (lo + tol))
    if ln > 1e-12 * r:
        f = share * exc / ln
        return True, f * ex, f * ey, f * ez, exc, False
    f = share * exc / np.sqrt(ux * ux + uy * uy + uz * uz)
    return True, f * ux, f * uy, f * uz, exc, False


@njit(cache=True, error_model="numpy")
def _lengths(pos, springs):
    m = springs.shape[0]
    out = np.empty(m)
    for e in range(m):
        i = springs[e, 0]
        j = springs[e, 1]
        dx = pos[j, 0] - pos[i, 0]
        dy = pos[j, 1] - pos[i, 1]
        dz = pos[j, 2] - pos[i, 2]
        out[e] = np.sqrt(dx * dx + dy * dy + dz * dz)
    return out


@njit(cache=True, error_model="numpy")
def _start(node_rank, driven, targets, constrained, rest, level, disp, queue):
    """Check the boundary condition (user numbering) and set up wavefront 0.

    Returns (code, item, K): code < 0 is an input error at item ``item`` (see _ERRORS);
    else wavefront 0 (the driven nodes at their targets, in memory order: a wavefront
    then touches nearby memory) fills ``queue[:K]``.
    """
    n = rest.shape[0]
    for i in range(n):  # the displacements are written as the nodes are placed (the
        level[i] = PASSIVE  # constrained ones below, the unreached ones at the map-back)
    nd = driven.shape[0]
    for i in range(nd):
        if driven[i] < 0 or driven[i] >= n:
            return -1, i, 0
        d = node_rank[driven[i]]
        if level[d] == 0:
            return -2, i, 0
        level[d] = 0
        for c in range(3):
            x = targets[i, c]
            if not (x - x == 0.0):
                return -3, i, 0
            disp[d, c] = x - rest[d, c]
    for i in range(constrained.shape[0]):
        if constrained[i] < 0 or constrained[i] >= n:
            return -4, i, 0
        c = node_rank[constrained[i]]
        if level[c] == 0:
            return -5, i, 0
        level[c] = CONSTRAINED
        disp[c, 0] = 0.0
        disp[c, 1] = 0.0
        disp[c, 2] = 0.0
    if 16 * nd >= n:  # many driven nodes: a scan of the levels is cheaper than a sort
        q = 0
        for i in range(n):
            if level[i] == 0:
                queue[q] = i
                q += 1
    else:
        di = np.empty(nd, dtype=np.int64)
        for i in range(nd):
            di[i] = node_rank[driven[i]]
        di.sort()
        for q in range(nd):
            queue[q] = di[q]
    return 0, 0, nd


@njit(cache=True, error_model="numpy", inline="always")
def _discover(s, indptr, nbr, level, queue, qn):
    """§3.1 the passive neighbours of ``s`` become semi-active (WAITING)."""
    for h in range(indptr[s], indptr[s + 1]):
        t = nbr[h]
        if level[t] == PASSIVE:
            level[t] = WAITING
            queue[qn] = t
            qn += 1
    return qn


@njit(cache=True, error_model="numpy", inline="always")
def _hold_wave(qn, indptr, nbr, hrest, hold, off, stride, hop, src, queue, track):
    """One hold wavefront from the ``qn`` seeds in ``queue`` (``hold`` 0, ``src``
    themselves): a node's distance ``hold[off + i stride]`` (mm along the springs, ``inf``
    where none reaches it; the callers set it) becomes the shortest path's to the seeds,
    and ``src[i]`` the seed it comes from (-1 where none reaches it), kept only with
    ``track`` (a compile-time constant: the bodies' holds need it, rule 2 alone does not).
    A label-correcting wave (first in, first out; ``queue`` a ring of ``n`` slots,
    ``hop[i] == 1`` while ``i`` waits in it): a node whose distance falls is queued again,
    so a path of many short springs (a column of thin layers) wins over one of fewer,
    longer ones. Breadth-first by hops (the earlier reading) kept the fewest hops' least
    length, which depends on how the tissue is cut: on the phantom's 9-layer model the
    skin over the lower lip was 38.6 mm from the fixed bone where its column is 16.9 mm."""
    n = queue.shape[0]
    for j in range(qn):
        hop[queue[j]] = 1
    head = 0
    size = qn
    tail = qn % n
    while size > 0:
        a = queue[head]
        head = head + 1 if head + 1 < n else 0
        size -= 1
        hop[a] = 0
        xa = hold[off + a * stride]
        sa = src[a] if track else -1
        for h in range(indptr[a], indptr[a + 1]):
            t = nbr[h]
            x = xa + hrest[h]
            if x < hold[off + t * stride]:
                hold[off + t * stride] = x
                if track:
                    src[t] = sa
                if hop[t] != 1:
                    hop[t] = 1
                    queue[tail] = t
                    tail = tail + 1 if tail + 1 < n else 0
                    size += 1


@njit(cache=True, error_model="numpy")
def _group_holds(seeds, seed_group, ngroups, constrained, indptr, nbr, hrest, hold, info,
                 dist, src, hop, queue):
    """The consistent law's holds (rules 2 and 5), for ``ngroups`` bodies of driven nodes
    (``seeds``, internal numbers, with their body ``seed_group`` in ``0..ngroups - 1``)
    and the ``constrained`` nodes (internal numbers; "body" ``ngroups``, the fixed bone).

    One hold wavefront per body and one from the constrained nodes (:func:`_hold_wave`);
    with ``G = ngroups + 1`` and ``n`` nodes it writes, for every node ``i`` and body
    ``g``: ``hold[i G + g]`` the distance (mm, along the springs) from ``i`` to the nearest
    node of ``g`` and ``info[n + i G + g]`` that node (``inf``, -1 where none is reached),
    and ``info[i]`` the body nearest to ``i`` (its own body; the lower number on a tie, -1
    if no driven node is reached), and ``hold[G n + i]`` the distance from ``i`` to the
    nearest driven node of any body (rule 2's own bone: the same whether segments moved
    alike are one body or several). For several bodies (``ngroups >= 2``); one body's
    holds are :func:`_rule2_holds`'."""
    n = queue.shape[0]
    gg = ngroups + 1
    for i in range(n):
        info[i] = -1
        dist[i] = np.inf
    for g in range(gg):
        for i in range(n):
            hold[i * gg + g] = np.inf
            src[i] = -1
            hop[i] = -1
        qn = 0
        if g < ngroups:
            for j in range(seeds.shape[0]):
                c = seeds[j]
                if seed_group[j] == g and hop[c] < 0:
                    hop[c] = 0
                    hold[c * gg + g] = 0.0
                    src[c] = c
                    queue[qn] = c
                    qn += 1
        else:
            for j in range(constrained.shape[0]):
                c = constrained[j]
                if hop[c] < 0:
                    hop[c] = 0
                    hold[c * gg + g] = 0.0
                    src[c] = c
                    queue[qn] = c
                    qn += 1
        _hold_wave(qn, indptr, nbr, hrest, hold, g, gg, hop, src, queue, True)  # body g's
        for i in range(n):
            info[n + i * gg + g] = src[i]
            if g < ngroups and hold[i * gg + g] < dist[i]:
                dist[i] = hold[i * gg + g]
                info[i] = g
    base = gg * n  # rule 2's own bone: the distance to the nearest driven node of any body
    for i in range(n):
        hold[base + i] = np.inf
        hop[i] = -1
        src[i] = -1
    qn = 0
    for j in range(seeds.shape[0]):
        c = seeds[j]
        if hop[c] < 0:
            hop[c] = 0
            hold[base + c] = 0.0
            src[c] = c
            queue[qn] = c
            qn += 1
    _hold_wave(qn, indptr, nbr, hrest, hold, base, 1, hop, src, queue, True)  # from every driven node


@njit(cache=True, error_model="numpy")
def _rule2_holds(seeds, constrained, indptr, nbr, hrest, hold, hop, queue):
    """The consistent law's holds with one body (rule 2): the layout of :func:`_group_holds`
    with ``ngroups == 1`` (``hold[2 i + 1]`` the distance from node ``i`` to the nearest
    ``constrained`` node, ``hold[2 n + i]`` and ``hold[2 i]`` to the nearest driven node,
    ``seeds``; mm along the springs, ``inf`` where none is reached), the same values bit for
    bit, without the nearest nodes and bodies (``info``) that only several bodies read."""
    n = queue.shape[0]
    base = 2 * n
    for w in range(2):  # the driven nodes' wave (stride 1 at base), the constrained nodes'
        off, stride = (base, 1) if w == 0 else (1, 2)
        src = seeds if w == 0 else constrained
        for i in range(n):
            hold[off + i * stride] = np.inf
            hop[i] = -1
        qn = 0
        for j in range(src.shape[0]):
            c = src[j]
            if hop[c] < 0:
                hop[c] = 0
                hold[off + c * stride] = 0.0
                queue[qn] = c
                qn += 1
        _hold_wave(qn, indptr, nbr, hrest, hold, off, stride, hop, hop, queue, False)
    for i in range(n):
        hold[2 * i] = hold[base + i]


@njit(cache=True, error_model="numpy", inline="always")
def _held_length(r, hold_a, own_a, hold_s, own_share):
    """Rule 2: the length of the active spring A -> S (rest length ``r``) that the holder
    holds. Where A is tissue (``own_a > 0``), how far the spring brings S toward the
    holder (``hold_a - hold_s``, at most ``r``: along a chain toward the holder, ``r``,
    as before); but at least (and, where A is the bone itself, only) ``r`` times S's
    distance to its own bone over its distance to the holder (``own_share = min(1,
    own_s / hold_s)``, :func:`_own_share`): tissue nearer its moved bone than anything
    that holds it is held little, so a layer over a moved bone follows it."""
    toward = min(r, hold_a - hold_s) if own_a > 0.0 else 0.0
    return max(toward, r * own_share)


@njit(cache=True, error_model="numpy", inline="always")
def _own_share(own_s, hold_s):
    """Rule 2: ``min(1, own_s / hold_s)``, S's distance to its own bone over its distance
    to the holder (:func:`_held_length`); with one body a constant of S, computed once
    per node by :func:`_rule2_rigidity` rather than once per spring."""
    return min(1.0, own_s / hold_s)


@njit(cache=True, error_model="numpy", inline="always")
def _hold_share(s, t, r, hold, info, disp, n, bodies, hf, own_share):
    """Rules 2 and 5: the factor ``min(1, r phi_H / hold_H)`` (the largest over the bodies H
    but A's own, and the constrained nodes) that scales ``1 - alpha`` of the active spring
    A = ``t`` -> S = ``s`` of rest length ``r``. ``hold_H`` is the distance from S to H's
    nearest node, ``phi_H`` how much less than A that node moves: 1 for the constrained
    nodes, else ``max(0, 1 - |d_H| / |d_A|)`` (1 for a body at rest, 0 for one that moves
    as far as A or farther). 0 where nothing holds S.

    ``bodies`` is a compile-time constant (:data:`_BODIES`): False where one body moves
    (rule 2 alone: every node's own body is 0 and only the constrained nodes hold), True
    where several do. With the search over the bodies compiled into the one-body kernels
    too, where it never runs, their placement loop took 2-2.8 times as long (measured on
    the benchmark lattices once rule 2's held length had made that branch longer).

    With one body the factor depends on the holds alone, so :func:`_rule2_rigidity` calls
    it once per half-edge and boundary pattern, with S's own values read once per node:
    ``hf`` its hold (``hold[2 s + 1]``) and ``own_share`` (:func:`_own_share`; only read
    where ``hf`` is finite); with several the arguments are unused."""
    if not bodies:  # one body: only the constrained nodes hold (rule 2)
        if hf == np.inf:  # nothing holds S
            return 0.0
        # hold[2 t] is A's distance to the nearest driven node (rule 2's own bone; the
        # copy of hold[2 n + t] that _rule2_holds writes beside hold[2 t + 1]: one cache line)
        return min(1.0, _held_length(r, hold[2 * t + 1], hold[2 * t], hf, own_share) / hf)
    gg = info.shape[0] // n - 1
    own = info[t]
    base = gg * n  # the distances to the nearest driven node (rule 2's own bone)
    ax = disp[t, 0]
    ay = disp[t, 1]
    az = disp[t, 2]
    da2 = ax * ax + ay * ay + az * az
    bphi = 0.0
    bh = np.inf
    bg = -1
    for g in range(gg):
        if g == own:
            continue
        hh = hold[s * gg + g]
        if hh == np.inf:
            continue
        phi = 1.0
        if g < gg - 1:  # another body: it holds by as much as it moves less than A
            hn = info[n + s * gg + g]
            hx = disp[hn, 0]
            hy = disp[hn, 1]
            hz = disp[hn, 2]
            dh2 = hx * hx + hy * hy + hz * hz
            if dh2 >= da2:
                continue
            if dh2 > 0.0:
                phi = 1.0 - np.sqrt(dh2 / da2)
        if phi * bh > bphi * hh:  # phi / hh > bphi / bh
            bphi = phi
            bh = hh
            bg = g
    if bphi == 0.0:
        return 0.0
    held = _held_length(r, hold[t * gg + bg], hold[base + t], bh, _own_share(hold[base + s], bh))
    return min(1.0, (held * bphi) / bh)


@njit(cache=True, error_model="numpy")
def _rule2_rigidity(indptr, nbr, hrest, hmat, mtab, hold, out):
    """Rule 2 with one body, per half-edge ``h`` (S its owner, A = ``nbr[h]``): the active
    spring's ``1 - alpha`` times :func:`_hold_share` (the holds ``hold`` of
    :func:`_rule2_holds`), into ``out[h]``. With one body the factor depends on the
    holds and the rest length alone, not on the moves, so it is made once per boundary
    pattern (:func:`_rigidity` keeps it with the holds) and :func:`_place` reads it (in the
    wavefront's visiting order, :func:`_visit_rigidity`) instead of two distances of A's
    and a division per spring: the same operations on the same values, so the same bits."""
    n = indptr.shape[0] - 1
    for s in range(n):
        hf = hold[2 * s + 1]  # S's hold and own share, read once per node
        own_share = 0.0
        if hf != np.inf:
            own_share = _own_share(hold[2 * s], hf)
        for h in range(indptr[s], indptr[s + 1]):
            oma = mtab[hmat[h], _OMA]
            # one body (bodies=False): info and disp are never read (placeholders)
            oma *= _hold_share(s, nbr[h], hrest[h], hold, hmat, hold, n, False, hf, own_share)
            out[h] = oma


@njit(cache=True)
def _seed_wavefront(n, level, constrained, seeds, queue):
    """Levels at the start of a wavefront over ``n`` nodes: every node PASSIVE, the
    constrained ones CONSTRAINED, the seeds 0; wavefront 0 (the seeds in memory order, as
    :func:`_start` puts it) into ``queue``. Returns its length."""
    for i in range(n):
        level[i] = PASSIVE
    for j in range(constrained.shape[0]):
        level[constrained[j]] = CONSTRAINED
    for j in range(seeds.shape[0]):
        level[seeds[j]] = 0
    qn = 0
    for i in range(n):
        if level[i] == 0:
            queue[qn] = i
            qn += 1
    return qn


@njit(cache=True, error_model="numpy")
def _visit_rigidity(indptr, nbr, hrest, hmat, mtab, hold, seeds, constrained, level, queue, out):
    """Rule 2 with one body: the rigidities of :func:`_rule2_rigidity` (the same operations
    on the same values, from the holds ``hold`` of :func:`_rule2_holds`) of the active
    springs only, in the order :func:`_propagate` visits them, into ``out``; returns how
    many. The wavefront's order depends only on the lattice and the boundary
    pattern (the driven nodes ``seeds`` and the ``constrained`` ones, internal numbers,
    valid and disjoint), not on the targets: wavefront 0 the driven nodes in memory order
    (:func:`_start`), then breadth first, each node's springs in CSR order, a node's
    active springs those to the previous wavefront. So :func:`_place` reads the next one
    (``hold[ri]``) where it read ``hold[h]``: the same values in the same operations, the
    same bits, from a sequential stream about 0.3 the size of one per half-edge
    (``level``, ``queue``: (N,) workspaces). Each active spring's record is
    :data:`_VISIT` values, ``out[_VISIT m:_VISIT (m + 1)]``: the rigidity, then the
    spring's constants that the other kernels compute per spring and solve
    (:func:`_constants`, and the weight ``1 / rest``), computed here once per boundary
    pattern (the same operations on the same values: the same bits)."""
    n = indptr.shape[0] - 1
    qn = _seed_wavefront(n, level, constrained, seeds, queue)
    m = 0
    qi = 0
    while qi < qn:
        s = queue[qi]
        qi += 1
        ls = level[s]
        hf = hold[2 * s + 1]  # S's hold and own share, read once per node
        own_share = 0.0
        if hf != np.inf:
            own_share = _own_share(hold[2 * s], hf)
        for h in range(indptr[s], indptr[s + 1]):
            t = nbr[h]
            lt = level[t]
            if lt == PASSIVE:  # discovered: the next wavefront
                level[t] = ls + 1
                queue[qn] = t
                qn += 1
            elif ls > 0 and lt == ls - 1:  # an active spring of s: as _rule2_rigidity makes it
                r = hrest[h]
                mid = hmat[h]
                oma = mtab[mid, _OMA]
                oma *= _hold_share(s, t, r, hold, hmat, hold, n, False, hf, own_share)
                lo, hi, bor, dmr = _constants(mtab, mid, r)
                v = _VISIT * m
                out[v] = oma
                out[v + 1] = 1.0 / r  # the weight of the stiffness-weighted mean
                out[v + 2] = lo
                out[v + 3] = hi
                out[v + 4] = bor
                out[v + 5] = dmr
                m += 1
    return m


@njit(cache=True, error_model="numpy", inline="always")
def _plan_sections(pi, n, mh):
    """The integer sections of a wavefront plan (:func:`_plan`) of a lattice of ``n`` nodes
    and ``mh`` half-edges, each of its largest size (the first ones used): after a header
    of 4 (reached nodes, wavefronts, active springs, box neighbours), ``queue`` (n),
    ``ends`` (n + 1), ``aoff`` (n + 1), ``at`` (mh), ``boff`` (n + 1), ``bt`` (mh),
    ``held`` (n)."""
    o = 4
    queue = pi[o:o + n]
    o += n
    ends = pi[o:o + n + 1]
    o += n + 1
    aoff = pi[o:o + n + 1]
    o += n + 1
    at = pi[o:o + mh]
    o += mh
    boff = pi[o:o + n + 1]
    o += n + 1
    bt = pi[o:o + mh]
    o += mh
    held = pi[o:o + n]
    return queue, ends, aoff, at, boff, bt, held


@njit(cache=True, error_model="numpy")
def _plan_wave(indptr, nbr, hrest, hmat, mtab, hold, seeds, constrained, level, qpos, pf, pi):
    """Rule 2 with one body, translations, ``anchor=True``: the wavefront's plan for this
    boundary pattern (:func:`_propagate_planned`). The wavefront's order, its levels and
    which springs of a node are active, into a node placed earlier in its own step or
    into a constrained node depend only on the lattice and the pattern, not on the
    targets (:func:`_visit_rigidity`: the same traversal), so they are laid out here once:
    ``queue`` (every reached node in visiting order, wavefront 0 first, in memory order),
    ``ends`` (``ends[k]``: the end in ``queue`` of wavefront ``k``), per placed node ``p``
    (its queue index less the driven nodes') its active springs ``aoff[p]:aoff[p + 1]``
    (the far node ``at``, the rest length ``ar`` and :func:`_visit_rigidity`'s record
    ``rec``, in CSR order), the nodes of its own wavefront placed before it
    ``bt[boff[p]:boff[p + 1]]`` (for the skip test's box), whether a constrained node
    neighbours it (``held``) and the weight sum of its stiffness-weighted mean
    (``wsum``: the active springs' ``1 / rest`` and the anchoring constrained
    neighbours', added in CSR order as :func:`_place` adds them: the same bits). The
    integers go to ``pi`` (:func:`_plan_sections`; its header: reached nodes, wavefronts,
    active springs, box neighbours), the records ``rec`` (:data:`_VISIT` values each), then
    ``ar`` (``mh`` each, the half-edges) and ``wsum`` (``n``) to ``pf``, each section of
    its largest size. Returns the number of reached nodes. ``level``, ``qpos``: (N,)
    workspaces."""
    n = indptr.shape[0] - 1
    mh = nbr.shape[0]
    queue, ends, aoff, at, boff, bt, held = _plan_sections(pi, n, mh)
    rec = pf[:_VISIT * mh]
    ar = pf[_VISIT * mh:(_VISIT + 1) * mh]
    wsum = pf[(_VISIT + 1) * mh:]
    qn = _seed_wavefront(n, level, constrained, seeds, queue)
    for qi in range(qn):
        qpos[queue[qi]] = qi
    nd = qn
    m = 0
    nb = 0
    nw = 0
    qi = 0
    while qi < qn:
        s = queue[qi]
        ls = level[s]
        if ls > nw:  # the first node of wavefront ls: wavefront ls - 1 ends here
            ends[nw] = qi
            nw = ls
        p = qi - nd
        if ls > 0:
            aoff[p] = m
            boff[p] = nb
        hf = hold[2 * s + 1]  # S's hold and own share, read once per node
        own_share = 0.0
        if hf != np.inf:
            own_share = _own_share(hold[2 * s], hf)
        ws = 0.0
        hd = 0
        for h in range(indptr[s], indptr[s + 1]):
            t = nbr[h]
            lt = level[t]
            if lt == PASSIVE:  # discovered: the next wavefront
                level[t] = ls + 1
                queue[qn] = t
                qpos[t] = qn
                qn += 1
            elif ls > 0 and lt == ls - 1:  # an active spring of s, as _visit_rigidity makes it
                r = hrest[h]
                mid = hmat[h]
                oma = mtab[mid, _OMA]
                oma *= _hold_share(s, t, r, hold, hmat, hold, n, False, hf, own_share)
                lo, hi, bor, dmr = _constants(mtab, mid, r)
                wt = 1.0 / r  # the weight of the stiffness-weighted mean
                v = _VISIT * m
                rec[v] = oma
                rec[v + 1] = wt
                rec[v + 2] = lo
                rec[v + 3] = hi
                rec[v + 4] = bor
                rec[v + 5] = dmr
                ar[m] = r
                at[m] = t
                m += 1
                ws += wt
            elif ls > 0 and lt == ls and qpos[t] < qi:  # placed before s in its wavefront
                bt[nb] = t
                nb += 1
            elif lt == CONSTRAINED:
                hd = 1
                if ls > 0:
                    ws += 1.0 / hrest[h]  # an anchor: a "stay at rest" proposal
        if ls > 0:
            wsum[p] = ws
            held[p] = hd
        qi += 1
    ends[nw] = qn
    aoff[qn - nd] = m
    boff[qn - nd] = nb
    pi[0] = qn
    pi[1] = nw
    pi[2] = m
    pi[3] = nb
    return qn


@njit(cache=True, error_model="numpy", inline="always")
def _cut_blend(s, fs, hold, info, rest, disp, n, cut):
    """Rule 6: the blend across a cut, one semi-active node S after its mean.

    ``e_S = sum_H c_SH phi_H t(d_H - d_B)`` over the bodies H but S's own B (``d_H``,
    ``d_B`` the moves of H's and B's nodes nearest to S, ``c_SH`` the weight of
    :func:`_cut_weights`, kept after the holds in ``hold``; ``phi_H = 1 - |d_H| / |d_B|``
    and only bodies that move less than B, as in rule 5; ``t`` the part perpendicular to
    S's column, the rest vector from B's nearest node to S) is the share of the other
    bodies' moves that S's bone move takes on. ``fs`` (the stiffness-weighted mean of
    ``alpha' f_A`` over S's active springs, counting only the A whose own body is S's,
    ``f = 1`` on the bone) is S's share ``f_S`` of its bone move (an A on another body
    carries a share of that body's move, not of S's: counted, it gave a node reached
    first from a still body an offset against the moving one); ``cut[S]`` keeps ``(f_S, f_S e_S)``, and once the wavefront has
    passed every placed node moves by its ``f_S e_S`` (:func:`_propagate`), so in the
    linear range (no saturation, no limit) ``d_S = f_S (d_B + e_S)`` and the offsets never
    enter the proposals (carried up the columns they compounded where the deformation
    saturates: a still segment moved by eps then changed the skin by 5.2 eps). Bodies
    moved alike give ``e = 0`` and change no bit."""
    gg = info.shape[0] // n - 1
    ng = gg - 1
    own = info[s]
    ex = 0.0
    ey = 0.0
    ez = 0.0
    wb = (gg + 1) * n + s * ng  # the weights, after the holds
    col = False
    if own >= 0:
        bn = info[n + s * gg + own]
        bx = disp[bn, 0]
        by = disp[bn, 1]
        bz = disp[bn, 2]
        db2 = bx * bx + by * by + bz * bz
        nx = ny = nz = 0.0
        for g in range(ng):
            c = hold[wb + g]
            if c != 0.0 and db2 > 0.0:
                if not col:  # S's column: from its own bone's nearest node
                    col = True
                    nx = rest[s, 0] - rest[bn, 0]
                    ny = rest[s, 1] - rest[bn, 1]
                    nz = rest[s, 2] - rest[bn, 2]
                    nl = np.sqrt(nx * nx + ny * ny + nz * nz)
                    if nl > 0.0:
                        nx /= nl
                        ny /= nl
                        nz /= nl
                hn = info[n + s * gg + g]
                hx = disp[hn, 0] - bx
                hy = disp[hn, 1] - by
                hz = disp[hn, 2] - bz
                dh2 = disp[hn, 0] * disp[hn, 0] + disp[hn, 1] * disp[hn, 1] + disp[hn, 2] * disp[hn, 2]
                if dh2 >= db2:  # only a body that moves less than S's own holds it back
                    continue
                c *= 1.0 - np.sqrt(dh2 / db2)  # phi_H, as in rule 5
                pr = nx * hx + ny * hy + nz * hz  # only the move across S's column
                hx -= pr * nx
                hy -= pr * ny
                hz -= pr * nz
                ex += c * hx
                ey += c * hy
                ez += c * hz
    cut[s, 0] = fs
    ex *= fs
    ey *= fs
    ez *= fs
    cut[s, 1] = ex
    cut[s, 2] = ey
    cut[s, 3] = ez


@njit(cache=True, error_model="numpy", inline="always")
def _widen(lox, loy, loz, hix, hiy, hiz, x, y, z):
    """The box ``[lo, hi]`` widened to hold the point ``(x, y, z)``."""
    return min(lox, x), min(loy, y), min(loz, z), max(hix, x), max(hiy, y), max(hiz, z)


@njit(cache=True, error_model="numpy", inline="always")
def _box_reach(dx, dy, dz, lox, loy, loz, hix, hiy, hiz):
    """The square of the largest distance from ``d`` to a point of the box ``[lo, hi]`` (its
    farthest corner): a bound on ``|d - d_T|^2`` for every displacement ``d_T`` in the box
    (squared: the skip test compares it with the square of the node's gap, no root)."""
    ex = max(abs(dx - lox), abs(dx - hix))
    ey = max(abs(dy - loy), abs(dy - hiy))
    ez = max(abs(dz - loz), abs(dz - hiz))
    return ex * ex + ey * ey + ez * ez


@njit(cache=True, error_model="numpy", inline="always")
def _place(s, k, anchor, consistent, turn, bodies, hold, info, rest, indptr, nbr, hrest, hmat, mtab,
           level, disp, queue, qn, rot, cut, ri):
    """One semi-active node S of wavefront ``k + 1``: §3.1 discovery of its passive
    neighbours (wavefront ``k + 2``); §3.2-3.3 one proposal per active spring (and a
    "stay at rest" proposal per anchoring constrained neighbour); S takes their mean and
    its level. In the consistent law (``consistent``) a spring's ``1 - alpha`` is scaled
    by :func:`_hold_share` (rules 2 and 5: ``min(1, rest / hold)`` with ``hold`` the
    distance from S to the constrained nodes or another body that moves less than A;
    :func:`_group_holds` wrote ``hold`` and ``info``; with one body ``hold`` is that
    product per active spring in the order the wavefront visits them, with the spring's
    constants, the record at ``hold[_VISIT ri]`` the next one, :func:`_visit_rigidity`),
    its deformation is capped at ``|dr|``, and the mean
    weighted by ``1 / rest``; with rotations (``turn``, a compile-time constant) S turns
    by the same weighted mean of its drivers' rotations ``rot``, each times the spring's
    ``alpha`` (the anchors' rotation is zero). ``bodies`` (compile-time): several bodies
    hold (rule 5, :func:`_hold_share`).

    Returns (queue length, reach2, ri): ``reach2`` bounds ``|d_S - d_T|^2`` over S's placed
    neighbours T (active, constrained, or semi-active placed earlier in this step), from
    the box around their displacements (:func:`_box_reach`), for the skip test of the
    first limit check; ``ri`` the index of the next active spring's rigidity (one body,
    consistent law; unchanged otherwise)."""
    ax = 0.0
    ay = 0.0
    az = 0.0
    bx = 0.0
    by = 0.0
    bz = 0.0
    cnt = 0
    wsum = 0.0
    held = False
    n = level.shape[0]
    fs = 0.0  # rule 6 (bodies): the share f of the bone move, over the active springs
    lox = loy = loz = np.inf  # the box around the placed neighbours' displacements
    hix = hiy = hiz = -np.inf
    sx = rest[s, 0]  # S's rest position, read once (a proposal reads it per spring)
    sy = rest[s, 1]
    sz = rest[s, 2]
    for h in range(indptr[s], indptr[s + 1]):
        t = nbr[h]
        lt = level[t]
        if lt == k:
            lox, loy, loz, hix, hiy, hiz = _widen(lox, loy, loz, hix, hiy, hiz,
                                                  disp[t, 0], disp[t, 1], disp[t, 2])
            r = hrest[h]
            if consistent and not bodies:  # rule 2, one body: 1 - alpha times the hold share,
                v = _VISIT * ri  # and the spring's constants, per active spring in visiting
                ri += 1  # order, for this pattern (_visit_rigidity: read in sequence)
                oma = hold[v]
                wt = hold[v + 1]
                lo = hold[v + 2]
                hi = hold[v + 3]
                bor = hold[v + 4]
                dmr = hold[v + 5]
            else:
                mid = hmat[h]
                lo, hi, bor, dmr = _constants(mtab, mid, r)
                oma = mtab[mid, _OMA]
                wt = 1.0 / r
                if consistent:  # rigidity per unit length: 1 - alpha scaled by rest / hold
                    oma *= _hold_share(s, t, r, hold, info, disp, n, bodies, np.inf, 0.0)
            px, py, pz = _proposal(rest, disp, sx, sy, sz, t, r, lo, hi, bor, dmr, oma, consistent,
                                   turn, rot)
            if consistent:  # stiffness-weighted mean: a spring of rest length r weighs 1 / r
                ax += wt * px
                ay += wt * py
                az += wt * pz
                wsum += wt
                if turn:
                    f = wt * (1.0 - oma)
                    bx += f * rot[t, 0]
                    by += f * rot[t, 1]
                    bz += f * rot[t, 2]
                if bodies and info[t] == info[s]:  # rule 6: S's share of its bone move,
                    fs += wt * (1.0 - oma) * cut[t, 0]  # from the A's on the same body
            else:
                ax += px
                ay += py
                az += pz
            cnt += 1
        elif lt == k + 1:  # a semi-active neighbour placed earlier in this step (tested
            # before the passive and constrained ones: the placement 0.97x, module notes)
            lox, loy, loz, hix, hiy, hiz = _widen(lox, loy, loz, hix, hiy, hiz,
                                                  disp[t, 0], disp[t, 1], disp[t, 2])
        elif lt == PASSIVE:
            level[t] = WAITING
            queue[qn] = t
            qn += 1
        elif lt == CONSTRAINED:
            held = True
            if anchor:
                cnt += 1
                wsum += 1.0 / hrest[h]
    if held:  # a constrained neighbour stays at rest
        lox, loy, loz, hix, hiy, hiz = _widen(lox, loy, loz, hix, hiy, hiz, 0.0, 0.0, 0.0)
    if consistent:
        disp[s, 0] = ax / wsum
        disp[s, 1] = ay / wsum
        disp[s, 2] = az / wsum
        if turn:
            rot[s, 0] = bx / wsum
            rot[s, 1] = by / wsum
            rot[s, 2] = bz / wsum
        if bodies:
            _cut_blend(s, fs / wsum, hold, info, rest, disp, n, cut)
    else:
        disp[s, 0] = ax / cnt
        disp[s, 1] = ay / cnt
        disp[s, 2] = az / cnt
    level[s] = k + 1
    return qn, _box_reach(disp[s, 0], disp[s, 1], disp[s, 2], lox, loy, loz, hix, hiy, hiz), ri


@njit(cache=True, error_model="numpy", inline="always")
def _placed(lt, k):
    """Whether a node of level ``lt`` is placed during step ``k``: active, done, placed
    semi-active (level ``k + 1``) or constrained (never moves)."""
    return lt >= 0 or lt == CONSTRAINED


@njit(cache=True, error_model="numpy", inline="always")
def _flag(s, k, rest, indptr, nbr, hrest, hmat, mtab, level, disp, stamp, stamp_id, chk, nchk):
    """§3.3 first limit check, folded into the placement: each spring of the newly placed S
    whose far end is placed too (active, constrained, or semi-active and placed earlier in
    this step) is checked once; both ends of a violating spring that the correction may
    move are put on the check list ``chk``."""
    kk = k + 1
    sx = rest[s, 0]  # S's rest position and displacement, read once per node
    sy = rest[s, 1]
    sz = rest[s, 2]
    dx = disp[s, 0]
    dy = disp[s, 1]
    dz = disp[s, 2]
    for h in range(indptr[s], indptr[s + 1]):
        t = nbr[h]
        lt = level[t]
        if not _placed(lt, k):
            continue
        ex, ey, ez, _ux, _uy, _uz = _spring_vector(rest, disp, sx, sy, sz, dx, dy, dz, t)
        if _violates(ex, ey, ez, hrest[h], mtab, hmat[h]):
            if stamp[s] != stamp_id:
                stamp[s] = stamp_id
                chk[nchk] = s
                nchk += 1
            if lt == kk and stamp[t] != stamp_id:
                stamp[t] = stamp_id
                chk[nchk] = t
                nchk += 1
    return nchk


@njit(cache=True, error_model="numpy", inline="always")
def _node_correction(s, k, rest, indptr, nbr, hrest, hmat, mtab, level, disp, flag, stamp,
                     stamp_id, chk, nchk, settle=False, atlimit=False):
    """§3.3 the correction of one semi-active node S: the mean of the limit corrections of
    its violating springs (semi-active: S moves half; into a placed node: all of it), as
    (cx, cy, cz, count, nchk, moves, e2). With ``flag`` (a compile-time constant; S has just
    moved) the far end T of each violating semi-active spring that is not on the check
    list yet (``stamp[T] != stamp_id``) is put on ``chk``, so one pass over S's springs
    gives S's next correction and its neighbours to check (:func:`_correct`). With
    ``settle`` (a compile-time constant; rule 6, :func:`_settle`) every tissue node counts
    as semi-active and every driven or constrained one as placed. With ``atlimit`` (a
    compile-time constant: the consistent law, rule 7) a spring at a limit (within the
    tolerance) counts in the mean with a zero correction, and ``e2`` is the sum of the
    squared excesses of S's violating springs (mm^2; 0 otherwise). ``moves``: S has a
    violating spring (``count`` > 0 in the paper's law)."""
    kk = k + 1
    cx = 0.0
    cy = 0.0
    cz = 0.0
    nv = 0
    na = 0
    e2 = 0.0
    sx = rest[s, 0]  # S's rest position and displacement, read once per node (nothing
    sy = rest[s, 1]  # here writes a displacement)
    sz = rest[s, 2]
    dx = disp[s, 0]
    dy = disp[s, 1]
    dz = disp[s, 2]
    for h in range(indptr[s], indptr[s + 1]):
        t = nbr[h]
        lt = level[t]
        if settle:
            if lt > 0:
                share = 0.5
            elif lt == 0 or lt == CONSTRAINED:
                share = 1.0
            else:
                continue
        elif lt == kk:
            share = 0.5
        elif _placed(lt, k):
            share = 1.0
        else:
            continue
        ex, ey, ez, ux, uy, uz = _spring_vector(rest, disp, sx, sy, sz, dx, dy, dz, t)
        r = hrest[h]
        mid = hmat[h]
        bad, fx, fy, fz, xs, at = _limit_correction(ex, ey, ez, ux, uy, uz, r, mtab, mid, share)
        if bad:
            cx -= fx
            cy -= fy
            cz -= fz
            nv += 1
            if atlimit:
                e2 += xs * xs
            if flag and lt == kk and stamp[t] != stamp_id:
                stamp[t] = stamp_id
                chk[nchk] = t
                nchk += 1
        elif atlimit and at:
            na += 1
    return cx, cy, cz, nv + na, nchk, nv > 0, e2


@njit(cache=True, error_model="numpy", inline="always")
def _stalled(eprev, en):
    """Rule 7's stopping rule: the sweep about to be applied starts from a state whose
    squared excess ``en`` (summed over the listed nodes' violating springs, mm^2) is within
    ``STALL`` (relative) of the previous sweep's ``eprev``: the sweeps no longer bring the
    springs nearer their limits (limits that cannot all be met), so they end here."""
    return eprev < np.inf and abs(eprev - en) <= STALL * eprev


@njit(cache=True, error_model="numpy", inline="always")
def _correct_body(k, nchk, max_sweeps, rest, indptr, nbr, hrest, hmat, mtab, level, disp,
                  corr, chk, moved, stamp, stamp_id, atlimit):
    """The sweeps of :func:`_correct` (the paper's rule) and :func:`_correct_limits` (rule 7:
    ``atlimit``, a compile-time constant)."""
    sweeps = 0
    npre = 0  # moved[:npre]: nodes whose next correction (corr) is computed and non-zero
    eprev = np.inf
    epre = 0.0  # rule 7: the squared excess of moved[:npre], from the state now
    for _sw in range(max_sweeps):
        nmv = npre
        en = epre
        for ci in range(nchk):
            s = chk[ci]
            cx, cy, cz, nv, _n, mv, e2 = _node_correction(s, k, rest, indptr, nbr, hrest, hmat,
                                                          mtab, level, disp, False, stamp,
                                                          stamp_id, chk, 0, False, atlimit)
            if mv:
                corr[s, 0] = cx / nv
                corr[s, 1] = cy / nv
                corr[s, 2] = cz / nv
                moved[nmv] = s
                nmv += 1
                en += e2
        if nmv == 0:
            break
        if atlimit:
            if _stalled(eprev, en):
                break
            eprev = en
        sweeps += 1
        stamp_id += 1
        for mi in range(nmv):  # apply the sweep
            s = moved[mi]
            disp[s, 0] += corr[s, 0]
            disp[s, 1] += corr[s, 1]
            disp[s, 2] += corr[s, 2]
            stamp[s] = stamp_id
        npre = 0
        nchk = 0
        epre = 0.0
        for mi in range(nmv):  # the moved nodes' next corrections; their neighbours to list
            s = moved[mi]
            cx, cy, cz, nv, nchk, mv, e2 = _node_correction(s, k, rest, indptr, nbr, hrest, hmat,
                                                            mtab, level, disp, True, stamp,
                                                            stamp_id, chk, nchk, False, atlimit)
            if mv:
                corr[s, 0] = cx / nv
                corr[s, 1] = cy / nv
                corr[s, 2] = cz / nv
                moved[npre] = s  # npre <= mi: the entries still to visit are untouched
                npre += 1
                epre += e2
    return sweeps, stamp_id


@njit(cache=True, error_model="numpy")
def _correct(k, nchk, max_sweeps, rest, indptr, nbr, hrest, hmat, mtab, level, disp,
             corr, chk, moved, stamp, stamp_id):
    """§3.3 Jacobi correction sweeps over wavefront ``k + 1``, starting from the nodes in
    ``chk[:nchk]`` (every node with a violating spring): the paper's rule (the paper's
    law; :func:`_correct_limits` is the consistent law's, rule 7). A sweep computes every
    listed node's correction from the same state, then applies them. The next sweep lists
    the nodes that moved and those of their semi-active neighbours whose spring to a moved
    node now violates its limits: a node that did not move, with no violating spring to
    a moved node, has only springs that were within their limits in the last sweep and
    did not change, so its correction would be zero (the list holds every node with a
    violating spring, sweep after sweep; the sweeps give what listing all the moved
    nodes' semi-active neighbours gave, bit for bit). One pass over a moved node's
    springs, once the sweep is applied, gives both its next correction (from the state
    the next sweep reads: nothing moves in between) and its neighbours to list
    (:func:`_node_correction` with ``flag``); the next sweep computes only theirs.
    Returns (sweeps run, stamp_id)."""
    return _correct_body(k, nchk, max_sweeps, rest, indptr, nbr, hrest, hmat, mtab, level, disp,
                         corr, chk, moved, stamp, stamp_id, False)


@njit(cache=True, error_model="numpy")
def _correct_limits(k, nchk, max_sweeps, rest, indptr, nbr, hrest, hmat, mtab, level, disp,
                    corr, chk, moved, stamp, stamp_id):
    """:func:`_correct` with rule 7 (the consistent law): a node's mean counts its springs
    at a limit too (with a zero correction), and the sweeps end when the squared excess
    stalls (:func:`_stalled`). The same lists: a node whose springs did not change and
    none of which violates has a zero correction whatever its springs at a limit."""
    return _correct_body(k, nchk, max_sweeps, rest, indptr, nbr, hrest, hmat, mtab, level, disp,
                         corr, chk, moved, stamp, stamp_id, True)


@njit(cache=True, error_model="numpy")
def _settle(qn, max_sweeps, queue, rest, indptr, nbr, hrest, hmat, mtab, level, disp, corr,
            chk, moved, stamp, sid):
    """Rule 6: §3.3 Jacobi correction sweeps once the offsets are added, over the placed
    tissue nodes ``queue[:qn]`` (level > 0): a spring outside its limits is brought back
    to the nearest one, half by each end where both are tissue, all by the tissue end
    where the other is driven or constrained; with rule 7's mean and stopping rule (only
    the consistent law has several bodies). The first sweep lists every tissue node,
    the next ones the nodes that moved and their tissue neighbours (any other node's
    springs did not change, so its correction stays zero: the same result as sweeping
    them all). Returns (sweeps run, stamp id)."""
    nchk = 0
    for qi in range(qn):
        s = queue[qi]
        if level[s] > 0:
            chk[nchk] = s
            nchk += 1
    sweeps = 0
    eprev = np.inf
    for _sw in range(max_sweeps):
        nmv = 0
        en = 0.0
        for ci in range(nchk):
            s = chk[ci]
            cx, cy, cz, nv, _n, mv, e2 = _node_correction(s, 0, rest, indptr, nbr, hrest, hmat, mtab,
                                                          level, disp, False, stamp, sid, chk, nchk,
                                                          True, True)
            if mv:
                corr[s, 0] = cx / nv
                corr[s, 1] = cy / nv
                corr[s, 2] = cz / nv
                moved[nmv] = s
                nmv += 1
                en += e2
        if nmv == 0 or _stalled(eprev, en):
            break
        eprev = en
        sweeps += 1
        sid += 1
        for mi in range(nmv):
            s = moved[mi]
            disp[s, 0] += corr[s, 0]
            disp[s, 1] += corr[s, 1]
            disp[s, 2] += corr[s, 2]
            stamp[s] = sid
            chk[mi] = s
        nchk = nmv
        for mi in range(nmv):
            s = moved[mi]
            for h in range(indptr[s], indptr[s + 1]):
                t = nbr[h]
                if level[t] > 0 and stamp[t] != sid:
                    stamp[t] = sid
                    chk[nchk] = t
                    nchk += 1
    return sweeps, sid


@njit(cache=True)
def _to_user_order(node_rank, level, disp, rest_e, pos_e, level_e):
    """A kernel's answer back in the user's node numbering: each node's level and position
    (rest + displacement; a node never reached stays at rest, its displacement zeroed)."""
    for i in range(rest_e.shape[0]):
        ii = node_rank[i]
        li = level[ii]
        level_e[i] = li
        if li == PASSIVE:  # never reached: at rest (no step wrote its displacement)
            disp[ii, 0] = 0.0
            disp[ii, 1] = 0.0
            disp[ii, 2] = 0.0
        for c in range(3):
            pos_e[i, c] = rest_e[i, c] + disp[ii, c]


@njit(cache=True, error_model="numpy", inline="always")
def _propagate(rest, indptr, nbr, hrest, hmat, mtab, gap, node_rank, rest_e, driven, targets,
               constrained, max_sweeps, anchor, law, level, disp, queue, corr, chk,
               moved, stamp, clock, hold, info, pos_e, level_e, rot_in, rot, cut):
    """One MSC solve (paper §3) from the rest state; see the module docstring.

    Inputs in the user's numbering (driven, targets, constrained, rest_e); the lattice in
    the internal one. Writes ``disp``/``level`` (internal) and ``pos_e``/``level_e`` (user).
    The consistent law reads the holds ``hold``/``info`` (:func:`_group_holds`, computed
    before the kernel for this boundary pattern; with one body ``hold`` is each active
    spring's rigidity in the order this wavefront visits them, :func:`_visits`; code -6,
    with a = the springs visited and b = the rigidities given, where they differ). ``stamp`` marks list membership with ids drawn from
    ``clock[0]``, which only grows, so ``stamp`` is never reset.
    Returns (code, a, b): code < 0 is an input error at item a; code == 0 is success with
    a = wavefront steps, b = correction sweeps run. ``law`` is a compile-time constant:
    0 the paper's law, 1 the consistent law, 2 (``_TURNING``) the consistent law with
    rule 4 (``rot_in`` the (K, 3) rotation vectors of the driven nodes, ``rot`` an (N, 3)
    workspace; other laws never read them). The kernel is compiled once per code
    (:func:`_propagate_paper`, :func:`_propagate_consistent`, :func:`_propagate_turning`),
    so the paper's law pays nothing for the consistent law's rules, a translation
    nothing for rule 4, and none for a branch between them. (At most 30 parameters: a
    longer call is compiled by CPython as ``f(*args)``, which numba cannot inline.)
    """
    consistent = law % _BODIES >= 1
    turn = law % _BODIES == _TURNING
    bodies = law >= _BODIES
    code, item, qn = _start(node_rank, driven, targets, constrained, rest, level, disp, queue)
    if code < 0:
        return code, item, 0
    if turn:  # rule 4: the driven nodes' rotations (a placed node's is written by _place
        # before any spring reads it, so nothing else needs a reset)
        for i in range(driven.shape[0]):
            d = node_rank[driven[i]]
            for c in range(3):
                rot[d, c] = rot_in[i, c]
    if bodies:  # rule 6: a driven node carries all of its move and no blend
        for qi in range(qn):
            d = queue[qi]
            cut[d, 0] = 1.0
            cut[d, 1] = 0.0
            cut[d, 2] = 0.0
            cut[d, 3] = 0.0
    end = qn  # §3.1 wavefront 0: the driven nodes (active); their neighbours: semi-active
    for qi in range(end):
        qn = _discover(queue[qi], indptr, nbr, level, queue, qn)
    k = 0
    sweeps = 0
    stamp_id = clock[0]
    ri = 0  # one body, consistent law: the next active spring's record, hold[_VISIT ri]
    while qn > end:  # queue[end:nxt]: wavefront k + 1, the semi-active nodes
        nxt = qn
        stamp_id += 1
        nchk = 0
        for qi in range(end, nxt):
            s = queue[qi]
            # §3.1 discovery of wavefront k + 2; §3.2-3.3 proposals; S takes their mean
            qn, reach2, ri = _place(s, k, anchor, consistent, turn, bodies, hold, info, rest,
                                    indptr, nbr, hrest, hmat, mtab, level, disp, queue, qn, rot,
                                    cut, ri)
            # §3.3 limit check of S's springs whose far end is placed, skipped where it
            # cannot fail (module notes, "Speed"): a spring S-T changes its length by at
            # most |d_S - d_T| <= sqrt(reach2); squares compared (a gap < 0: always checked;
            # their rounding is far inside the gap's 1e-6 margin, so no test that could
            # fail is skipped and the results are those of the root's test, bit for bit)
            g = gap[s]
            if g < 0.0 or reach2 > g * g:
                nchk = _flag(s, k, rest, indptr, nbr, hrest, hmat, mtab, level, disp, stamp,
                             stamp_id, chk, nchk)
        if nchk > 0 and max_sweeps > 0:
            # §3.3 springs outside their limits are corrected (Jacobi sweeps)
            if consistent:  # rule 7: the mean counts springs at a limit; a stall ends it
                nsw, stamp_id = _correct_limits(k, nchk, max_sweeps, rest, indptr, nbr, hrest,
                                                hmat, mtab, level, disp, corr, chk, moved,
                                                stamp, stamp_id)
            else:
                nsw, stamp_id = _correct(k, nchk, max_sweeps, rest, indptr, nbr, hrest, hmat,
                                         mtab, level, disp, corr, chk, moved, stamp, stamp_id)
            sweeps += nsw
        end = nxt  # §3.1 the semi-active nodes become active, the active ones done
        k += 1
    clock[0] = stamp_id
    if consistent and not bodies and _VISIT * ri != hold.shape[0]:  # the rigidities were made
        return -6, ri, hold.shape[0] // _VISIT  # for another wavefront (never, by _visits)
    if bodies:  # rule 6: every placed node takes on its offset f_S e_S (after the wavefront)
        for qi in range(qn):
            s = queue[qi]
            if level[s] > 0:
                disp[s, 0] += cut[s, 1]
                disp[s, 1] += cut[s, 2]
                disp[s, 2] += cut[s, 3]
        if max_sweeps > 0:
            nsw, stamp_id = _settle(qn, SETTLE_SWEEPS * max_sweeps, queue, rest, indptr, nbr, hrest, hmat, mtab,
                                    level, disp, corr, chk, moved, stamp, stamp_id)
            sweeps += nsw
        clock[0] = stamp_id
    _to_user_order(node_rank, level, disp, rest_e, pos_e, level_e)
    return 0, k, sweeps


@njit(cache=True, error_model="numpy")
def _propagate_paper(rest, indptr, nbr, hrest, hmat, mtab, gap, node_rank, rest_e, driven,
                     targets, constrained, max_sweeps, anchor, level, disp, queue,
                     corr, chk, moved, stamp, clock, hold, info, pos_e, level_e):
    """:func:`_propagate` with the paper's law (``law == 0``; rotations do not apply, so
    ``rot_in``/``rot`` get placeholders that the compiled code never reads)."""
    return _propagate(rest, indptr, nbr, hrest, hmat, mtab, gap, node_rank, rest_e, driven,
                      targets, constrained, max_sweeps, anchor, 0, level, disp,
                      queue, corr, chk, moved, stamp, clock, hold, info, pos_e, level_e, targets,
                      disp, disp)


@njit(cache=True, error_model="numpy")
def _propagate_consistent(rest, indptr, nbr, hrest, hmat, mtab, gap, node_rank, rest_e, driven,
                          targets, constrained, max_sweeps, anchor, level, disp,
                          queue, corr, chk, moved, stamp, clock, hold, info, pos_e, level_e):
    """:func:`_propagate` with the consistent law (``law == 1``), translations only (no
    rotations: ``rot_in``/``rot`` get placeholders that the compiled code never reads)."""
    return _propagate(rest, indptr, nbr, hrest, hmat, mtab, gap, node_rank, rest_e, driven,
                      targets, constrained, max_sweeps, anchor, 1, level, disp,
                      queue, corr, chk, moved, stamp, clock, hold, info, pos_e, level_e, targets,
                      disp, disp)


@njit(cache=True, error_model="numpy")
def _propagate_turning(rest, indptr, nbr, hrest, hmat, mtab, gap, node_rank, rest_e, driven,
                       targets, constrained, max_sweeps, anchor, level, disp, queue,
                       corr, chk, moved, stamp, clock, hold, info, pos_e, level_e, rot_in, rot):
    """:func:`_propagate` with the consistent law and rule 4 (``_TURNING``): ``rot_in`` the
    (K, 3) rotation vectors of the driven nodes, ``rot`` an (N, 3) workspace."""
    return _propagate(rest, indptr, nbr, hrest, hmat, mtab, gap, node_rank, rest_e, driven,
                      targets, constrained, max_sweeps, anchor, _TURNING, level, disp,
                      queue, corr, chk, moved, stamp, clock, hold, info, pos_e, level_e, rot_in,
                      rot, disp)


@njit(cache=True, error_model="numpy")
def _propagate_bodies(rest, indptr, nbr, hrest, hmat, mtab, gap, node_rank, rest_e, driven,
                      targets, constrained, max_sweeps, anchor, level, disp,
                      queue, corr, chk, moved, stamp, clock, hold, info, pos_e, level_e, cut):
    """:func:`_propagate_consistent` where several bodies hold (rules 5 and 6; ``law == 1 + _BODIES``;
    ``cut`` an (N, 4) workspace of rule 6)."""
    return _propagate(rest, indptr, nbr, hrest, hmat, mtab, gap, node_rank, rest_e, driven,
                      targets, constrained, max_sweeps, anchor, 1 + _BODIES, level, disp,
                      queue, corr, chk, moved, stamp, clock, hold, info, pos_e, level_e, targets,
                      disp, cut)


@njit(cache=True, error_model="numpy")
def _propagate_turning_bodies(rest, indptr, nbr, hrest, hmat, mtab, gap, node_rank, rest_e, driven,
                              targets, constrained, max_sweeps, anchor, level, disp, queue,
                              corr, chk, moved, stamp, clock, hold, info, pos_e, level_e, rot_in, rot, cut):
    """:func:`_propagate_turning` where several bodies hold (rules 5 and 6)."""
    return _propagate(rest, indptr, nbr, hrest, hmat, mtab, gap, node_rank, rest_e, driven,
                      targets, constrained, max_sweeps, anchor, _TURNING + _BODIES, level, disp,
                      queue, corr, chk, moved, stamp, clock, hold, info, pos_e, level_e, rot_in,
                      rot, cut)


@njit(cache=True, error_model="numpy")
def _propagate_planned(rest, indptr, nbr, hrest, hmat, mtab, gap, node_rank, rest_e, driven,
                       targets, constrained, max_sweeps, level, disp, queue, corr, chk, moved,
                       stamp, clock, pf, pi, pos_e, level_e):
    """:func:`_propagate_consistent` (one body, translations, ``anchor=True``) reading the
    wavefront's plan for this boundary pattern (:func:`_plan_wave`, kept with the holds:
    ``pi`` its integers, ``pf`` its records, :func:`_plan`) instead of finding it: no
    discovery, no scan of a node's springs for the active ones; the same proposals, means,
    box, first check and sweeps in the same order on the same values, so the same bits
    (``benchmarks/msc_snapshot.py``). Nodes not placed yet keep ``PASSIVE`` (the kernel's
    ``WAITING``, which only :func:`_place` tells apart, is not needed). Returns as
    :func:`_propagate`; code -6 where the plan was made for another wavefront 0 or
    another lattice (its sections' sizes)."""
    code, item, nd = _start(node_rank, driven, targets, constrained, rest, level, disp, queue)
    if code < 0:
        return code, item, 0
    n = rest.shape[0]
    mh = nbr.shape[0]
    if pi.shape[0] != 4 + 5 * n + 3 + 2 * mh or pf.shape[0] != (_VISIT + 1) * mh + n:
        return -6, pi.shape[0], pf.shape[0]
    qn = pi[0]
    nw = pi[1]
    pq, ends, aoff, at, boff, bt, held = _plan_sections(pi, n, mh)
    if qn < nd:
        return -6, qn, nd
    for qi in range(nd):
        if pq[qi] != queue[qi]:
            return -6, qn, nd
    ar = pf[_VISIT * mh:(_VISIT + 1) * mh]
    wsum = pf[(_VISIT + 1) * mh:]
    sweeps = 0
    stamp_id = clock[0]
    for k in range(nw):  # pq[ends[k]:ends[k + 1]]: wavefront k + 1
        stamp_id += 1
        nchk = 0
        for qi in range(ends[k], ends[k + 1]):
            s = pq[qi]
            p = qi - nd
            ax = 0.0
            ay = 0.0
            az = 0.0
            lox = loy = loz = np.inf  # the box around the placed neighbours' displacements
            hix = hiy = hiz = -np.inf
            sx = rest[s, 0]
            sy = rest[s, 1]
            sz = rest[s, 2]
            for j in range(aoff[p], aoff[p + 1]):  # the active springs, in CSR order
                t = at[j]
                lox, loy, loz, hix, hiy, hiz = _widen(lox, loy, loz, hix, hiy, hiz,
                                                      disp[t, 0], disp[t, 1], disp[t, 2])
                v = _VISIT * j
                px, py, pz = _proposal(rest, disp, sx, sy, sz, t, ar[j], pf[v + 2], pf[v + 3],
                                       pf[v + 4], pf[v + 5], pf[v], True, False, disp)
                wt = pf[v + 1]
                ax += wt * px
                ay += wt * py
                az += wt * pz
            for j in range(boff[p], boff[p + 1]):  # placed earlier in this wavefront
                t = bt[j]
                lox, loy, loz, hix, hiy, hiz = _widen(lox, loy, loz, hix, hiy, hiz,
                                                      disp[t, 0], disp[t, 1], disp[t, 2])
            if held[p]:  # a constrained neighbour stays at rest
                lox, loy, loz, hix, hiy, hiz = _widen(lox, loy, loz, hix, hiy, hiz, 0.0, 0.0, 0.0)
            ws = wsum[p]
            dx = ax / ws
            dy = ay / ws
            dz = az / ws
            disp[s, 0] = dx
            disp[s, 1] = dy
            disp[s, 2] = dz
            level[s] = k + 1
            reach2 = _box_reach(dx, dy, dz, lox, loy, loz, hix, hiy, hiz)
            g = gap[s]  # the skip test of _propagate
            if g < 0.0 or reach2 > g * g:
                nchk = _flag(s, k, rest, indptr, nbr, hrest, hmat, mtab, level, disp, stamp,
                             stamp_id, chk, nchk)
        if nchk > 0 and max_sweeps > 0:
            nsw, stamp_id = _correct_limits(k, nchk, max_sweeps, rest, indptr, nbr, hrest,
                                            hmat, mtab, level, disp, corr, chk, moved,
                                            stamp, stamp_id)
            sweeps += nsw
    clock[0] = stamp_id
    _to_user_order(node_rank, level, disp, rest_e, pos_e, level_e)
    return 0, nw, sweeps


#: The kernel of each law, indexed like :data:`LAWS` (translations only, one body).
_KERNELS = (_propagate_paper, _propagate_consistent)


@njit(cache=True, error_model="numpy")
def _strain(pos_e, springs_e, srest_e, smat_e, mtab, strain_e, bad):
    """Strain of every spring (user numbering) and its limit check (bad = 1); returns the
    number of springs outside their limits."""
    nbad = 0
    for e in range(springs_e.shape[0]):
        i = springs_e[e, 0]
        j = springs_e[e, 1]
        dx = pos_e[j, 0] - pos_e[i, 0]
        dy = pos_e[j, 1] - pos_e[i, 1]
        dz = pos_e[j, 2] - pos_e[i, 2]
        ln = np.sqrt(dx * dx + dy * dy + dz * dz)
        r = srest_e[e]
        strain_e[e] = ln / r - 1.0
        _lo, _hi, loc, hic = _limits(mtab, smat_e[e], r)
        if ln > hic or ln < loc:
            bad[e] = 1
            nbad += 1
        else:
            bad[e] = 0
    return nbad


@njit(cache=True, error_model="numpy")
def _gather(disp_i, node_rank, out):
    """``out[i] = disp_i[node_rank[i]]``: internal -> user numbering."""
    for i in range(out.shape[0]):
        ii = node_rank[i]
        for c in range(3):
            out[i, c] = disp_i[ii, c]


# --------------------------------------------------------------------------- data types


@dataclass(frozen=True, eq=False)
class Lattice:
    """A spring lattice ready to solve (build it with :func:`make_lattice`).

    Attributes
    ----------
    positions : (N, 3) float64 ndarray
        Rest positions in mm.
    springs : (M, 2) int64 ndarray
        Node index pairs.
    rest : (M,) float64 ndarray
        Rest lengths in mm.
    alpha, beta, d_max, s_max, c_max : (M,) float64 ndarray
        Per-spring material (see the module docstring; ``d_max``, ``s_max``, ``c_max`` are
        fractions of the rest length).
    indptr, nbr, hsp : ndarray
        CSR adjacency over the internal node numbers: for each half-edge its far node
        (internal) and its spring (user numbering), each node's list sorted by the far
        node's rest position.

    The private fields are precomputed for the kernel. Nodes get an internal number along
    a Morton (Z-order) curve of their rest positions (``_node_order`` internal -> user,
    ``_node_rank`` user -> internal), so that a wavefront touches nearby memory.
    """

    positions: np.ndarray
    springs: np.ndarray
    rest: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    d_max: np.ndarray
    s_max: np.ndarray
    c_max: np.ndarray
    indptr: np.ndarray
    nbr: np.ndarray
    hsp: np.ndarray
    _pos: np.ndarray  # (N, 3) rest positions, internal order
    _node_order: np.ndarray  # internal -> external node
    _node_rank: np.ndarray  # external -> internal node
    _hrest: np.ndarray  # (2M,) rest length of each half-edge's spring (CSR order)
    _mtab: np.ndarray  # (U, 5) distinct materials: 1 - alpha, beta, d_max, 1 - c_max, 1 + s_max
    _smat_e: np.ndarray  # (M,) material row of each spring, user's spring order
    _hmat: np.ndarray  # (2M,) material row of each half-edge's spring (CSR order)
    _gap: np.ndarray  # (N,) smallest room to a length limit among each node's springs, mm
    _scratch: dict = field(default_factory=dict, repr=False)

    @property
    def n_nodes(self) -> int:
        """N, the number of nodes."""
        return int(self.positions.shape[0])

    @property
    def n_springs(self) -> int:
        """M, the number of springs."""
        return int(self.springs.shape[0])

    def with_materials(self, *, alpha=None, beta=None, d_max=None, s_max=None,
                       c_max=None) -> "Lattice":
        """A copy with some materials replaced; the adjacency arrays are shared, not rebuilt.

        Parameters
        ----------
        alpha, beta, d_max, s_max, c_max : float or (M,) array, optional
            New materials (as for :func:`make_lattice`); None keeps the current one.

        Returns
        -------
        Lattice
            The lattice with the new materials.

        Examples
        --------
        >>> lat = make_lattice([[0.0, 0, 0], [1, 0, 0]], [[0, 1]])
        >>> stiff = lat.with_materials(alpha=0.9)
        >>> float(stiff.alpha[0]), stiff.nbr is lat.nbr
        (0.9, True)
        """
        m = self.n_springs
        new = {}
        for name, val in (("alpha", alpha), ("beta", beta), ("d_max", d_max),
                          ("s_max", s_max), ("c_max", c_max)):
            new[name] = getattr(self, name) if val is None else _material(name, val, m)
        _check_materials(**new)
        mtab, mid = _material_table(**new)
        hmat = np.ascontiguousarray(mid[self.hsp], dtype=np.int32)
        return replace(self, **new, _mtab=mtab, _smat_e=mid.astype(np.int32), _hmat=hmat,
                       _gap=_node_gap(self.indptr, self.nbr, self._pos, self._hrest, hmat, mtab),
                       _scratch={})


class MSCResult:
    """The outcome of one MSC solve (returned by :func:`solve`).

    Attributes
    ----------
    positions : (N, 3) float64 ndarray
        Deformed node positions in mm (``rest + displacement``).
    displacement : (N, 3) float64 ndarray
        Displacement of each node from its rest position in mm.
    level : (N,) int32 ndarray
        Wavefront level: 0 driven, ``k`` reached in step ``k``, -1 never reached (kept at
        rest), -2 constrained.
    strain : (M,) float64 ndarray
        ``length / rest - 1`` of each spring after the solve (dimensionless).
    violated : (V,) int64 ndarray
        Indices of the springs outside their limits after the solve.
    steps : int
        Number of wavefront steps (the largest level).
    sweeps : int
        Correction sweeps run over all steps.

    ``displacement``, ``strain`` and ``violated`` are computed on first access (an O(N)
    and an O(M) pass that a caller wanting only positions does not pay for).
    """

    __slots__ = ("positions", "level", "steps", "sweeps", "_lattice", "_disp", "_cache",
                 "__weakref__")

    def __init__(self, lattice: "Lattice", positions: np.ndarray, level: np.ndarray,
                 disp_internal: np.ndarray, steps: int, sweeps: int) -> None:
        self.positions = positions
        self.level = level
        self.steps = int(steps)
        self.sweeps = int(sweeps)
        self._lattice = lattice
        self._disp = disp_internal
        self._cache: dict = {}

    def __repr__(self) -> str:
        return (f"MSCResult(nodes={self.positions.shape[0]}, steps={self.steps}, "
                f"sweeps={self.sweeps})")

    @property
    def displacement(self) -> np.ndarray:
        """(N, 3) displacement of every node (mm), in the lattice's node order."""
        out = self._cache.get("displacement")
        if out is None:
            out = np.empty_like(self.positions)
            _gather(self._disp, self._lattice._node_rank, out)
            self._cache["displacement"] = out
        return out

    def _strain_violated(self) -> tuple[np.ndarray, np.ndarray]:
        if "strain" not in self._cache:
            lat = self._lattice
            m = lat.n_springs
            strain = np.empty(m)
            bad = np.empty(m, dtype=np.uint8)
            nbad = _strain(self.positions, lat.springs, lat.rest, lat._smat_e, lat._mtab,
                           strain, bad)
            self._cache["strain"] = strain
            self._cache["violated"] = (np.flatnonzero(bad) if nbad
                                       else np.zeros(0, dtype=np.int64))
        return self._cache["strain"], self._cache["violated"]

    @property
    def strain(self) -> np.ndarray:
        """Strain of every spring at the final positions."""
        return self._strain_violated()[0]

    @property
    def violated(self) -> np.ndarray:
        """Whether each spring is left outside its limits."""
        return self._strain_violated()[1]


# --------------------------------------------------------------------------- building

_RANGES = {
    "alpha": "in [0, 1]",
    "beta": "> 0",
    "d_max": ">= 0",
    "s_max": ">= 0",
    "c_max": "in [0, 1)",
}


def _floats(value, name: str) -> np.ndarray:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise SolverError(f"{name} must be numeric: {exc}") from None


def _material(name: str, value, m: int) -> np.ndarray:
    arr = _floats(value, name)
    if arr.ndim == 0:
        return np.full(m, float(arr))
    if arr.shape != (m,):
        raise SolverError(f"{name} must be a scalar or have shape ({m},), got {arr.shape}")
    return np.ascontiguousarray(arr)


def _check_materials(*, alpha, beta, d_max, s_max, c_max) -> None:
    tests = {
        "alpha": (alpha >= 0) & (alpha <= 1),
        "beta": beta > 0,
        "d_max": d_max >= 0,
        "s_max": s_max >= 0,
        "c_max": (c_max >= 0) & (c_max < 1),
    }
    values = {"alpha": alpha, "beta": beta, "d_max": d_max, "s_max": s_max, "c_max": c_max}
    for name, ok in tests.items():
        ok = ok & np.isfinite(values[name])
        if not ok.all():
            e = int(np.flatnonzero(~ok)[0])
            raise SolverError(
                f"{name} of spring {e} is {values[name][e]!r}; "
                f"it must be finite and {_RANGES[name]}")


def _material_table(*, alpha, beta, d_max, s_max, c_max) -> tuple[np.ndarray, np.ndarray]:
    """(U, 5) table of the distinct materials and the (M,) row of each spring."""
    cols = np.stack([1.0 - alpha, beta, d_max, 1.0 - c_max, 1.0 + s_max], axis=1)
    if cols.shape[0] == 0:
        return np.ones((1, 5)), np.zeros(0, dtype=np.int64)
    varying = ~(cols == cols[0]).all(axis=0)
    if not varying.any():
        return np.ascontiguousarray(cols[:1]), np.zeros(cols.shape[0], dtype=np.int64)
    # rows sorted lexicographically on the varying columns; a new row starts a new material
    v = cols[:, varying]
    order = np.lexsort(v.T[::-1])
    sv = v[order]
    new = np.empty(len(v), dtype=bool)
    new[0] = True
    new[1:] = (sv[1:] != sv[:-1]).any(axis=1)
    mid = np.empty(len(v), dtype=np.int64)
    mid[order] = np.cumsum(new) - 1
    return np.ascontiguousarray(cols[order][new]), mid


def _index_array(x, name: str) -> np.ndarray:
    try:
        arr = np.asarray(x)
    except (TypeError, ValueError) as exc:
        raise SolverError(f"{name} must be an array of node indices: {exc}") from None
    if arr.size == 0:
        return np.zeros(arr.shape if arr.ndim == 2 else (0,), dtype=np.int64)
    if arr.dtype.kind not in "iu":
        raise SolverError(f"{name} must hold integer node indices, got dtype {arr.dtype}")
    return np.ascontiguousarray(arr, dtype=np.int64)


def spring_lengths(positions: np.ndarray, springs: np.ndarray) -> np.ndarray:
    """Spring lengths, computed exactly as the solver computes them.

    Parameters
    ----------
    positions : (N, 3) array of float
        Node positions in mm.
    springs : (M, 2) array of int
        Node index pairs.

    Returns
    -------
    (M,) float64 ndarray
        The length of each spring in mm.

    Examples
    --------
    >>> spring_lengths([[0.0, 0, 0], [3, 4, 0]], [[0, 1]]).tolist()
    [5.0]
    """
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    sp = np.ascontiguousarray(springs, dtype=np.int64).reshape(-1, 2)
    return _lengths(pos, sp)


def make_lattice(positions: np.ndarray, springs: np.ndarray, *, rest: np.ndarray | None = None,
                 alpha=0.5, beta=3.0, d_max=0.3, s_max=0.3, c_max=0.3) -> Lattice:
    """Validate a spring lattice and precompute what every solve of it needs.

    Parameters
    ----------
    positions : (N, 3) array of float
        Rest positions of the nodes in mm.
    springs : (M, 2) array of int
        Node index pairs; every spring must have a non-zero rest length.
    rest : (M,) array of float, optional
        Rest lengths in mm (default: the geometric lengths; values within 1e-12 relative of
        them are snapped to them).
    alpha : float or (M,) array, optional
        Rigidity in [0, 1] (0 super-elastic, 1 rigid; §3.2), dimensionless.
    beta : float or (M,) array, optional
        Deformation rate > 0 (§3.3), dimensionless.
    d_max : float or (M,) array, optional
        Maximum deformation >= 0, a fraction of the rest length (§3.3).
    s_max, c_max : float or (M,) array, optional
        Hard stretch (>= 0) and compression (in [0, 1)) limits, fractions of the rest
        length: every length stays in ``[rest (1 - c_max), rest (1 + s_max)]``.

    Returns
    -------
    Lattice
        The lattice, ready for :func:`solve` and :func:`animate`.

    Raises
    ------
    SolverError
        On bad input: springs naming missing nodes, zero-length springs, non-finite
        positions or rest lengths, materials out of range, wrong shapes.

    Examples
    --------
    >>> lat = make_lattice([[0.0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0, 1], [1, 2], [2, 0]])
    >>> lat.n_nodes, lat.n_springs, round(float(lat.rest[2]), 4)
    (3, 3, 1.4142)
    """
    pos = _floats(positions, "positions")
    if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] == 0:
        raise SolverError(f"positions must have shape (N, 3) with N >= 1, got {pos.shape}")
    if not np.isfinite(pos).all():
        i = int(np.flatnonzero(~np.isfinite(pos).all(axis=1))[0])
        raise SolverError(f"position of node {i} is not finite")
    pos = np.ascontiguousarray(pos)
    n = pos.shape[0]
    sp = _index_array(springs, "springs")
    if sp.size == 0:
        sp = np.zeros((0, 2), dtype=np.int64)
    if sp.ndim != 2 or sp.shape[1] != 2:
        raise SolverError(f"springs must have shape (M, 2), got {sp.shape}")
    m = sp.shape[0]
    bad = (sp < 0) | (sp >= n)
    if bad.any():
        e = int(np.flatnonzero(bad.any(axis=1))[0])
        raise SolverError(f"spring {e} names node {sp[e].tolist()} outside 0..{n - 1}")
    geo = _lengths(pos, sp)
    zero = geo <= 0.0
    if zero.any():
        e = int(np.flatnonzero(zero)[0])
        raise SolverError(f"spring {e} between nodes {sp[e].tolist()} has zero length")
    if rest is None:
        rl = geo
    else:
        rl = _floats(rest, "rest")
        if rl.shape != (m,):
            raise SolverError(f"rest must have shape ({m},), got {rl.shape}")
        ok = np.isfinite(rl) & (rl > 0)
        if not ok.all():
            e = int(np.flatnonzero(~ok)[0])
            raise SolverError(f"rest length of spring {e} is {rl[e]!r}; it must be finite and > 0")
        rl = np.where(np.abs(rl - geo) <= 1e-12 * geo, geo, rl)
    mats = {name: _material(name, val, m) for name, val in
            (("alpha", alpha), ("beta", beta), ("d_max", d_max), ("s_max", s_max),
             ("c_max", c_max))}
    _check_materials(**mats)
    itype = np.int32 if max(n, m) < 2**31 - 1 else np.int64
    # internal numbering of the nodes along a Morton curve (memory locality)
    node_order = np.argsort(_morton(pos), kind="stable")
    node_rank = np.empty(n, dtype=np.int64)
    node_rank[node_order] = np.arange(n)
    ip = np.ascontiguousarray(pos[node_order])
    si = node_rank[sp]
    mtab, mid = _material_table(**mats)
    # CSR adjacency of half-edges, each node's list sorted by the far node's rest position
    owner = np.concatenate([si[:, 0], si[:, 1]])
    far = np.concatenate([si[:, 1], si[:, 0]])
    sid = np.concatenate([np.arange(m), np.arange(m)])
    order = np.lexsort((rl[sid], ip[far, 2], ip[far, 1], ip[far, 0], owner))
    hsp = sid[order]
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(owner, minlength=n), out=indptr[1:])
    hrest = np.ascontiguousarray(rl[hsp])
    hmat = np.ascontiguousarray(mid[hsp], dtype=np.int32)
    return Lattice(
        positions=pos, springs=sp, rest=np.ascontiguousarray(rl), **mats,
        indptr=indptr,
        nbr=np.ascontiguousarray(far[order], dtype=itype),
        hsp=np.ascontiguousarray(hsp, dtype=itype),
        _pos=ip, _node_order=node_order, _node_rank=node_rank,
        _hrest=hrest,
        _mtab=mtab, _smat_e=mid.astype(np.int32),
        _hmat=hmat, _gap=_node_gap(indptr, far[order], ip, hrest, hmat, mtab),
    )


def _node_gap(indptr: np.ndarray, nbr: np.ndarray, pos: np.ndarray, hrest: np.ndarray,
              hmat: np.ndarray, mtab: np.ndarray) -> np.ndarray:
    """(N,) for each node the least distance (mm) from a spring's length in the rest
    positions ``pos`` (internal order) to its length limits among its springs, slightly
    shrunk: a node that moves by less than this relative to all its neighbours together
    cannot put any of its springs outside their limits (the kernel then skips its limit
    check; see :func:`_propagate`). Negative where a spring is outside its limits at rest
    (given rest lengths far from the geometric ones): that node is always checked."""
    n = indptr.shape[0] - 1
    owner = np.repeat(np.arange(n), np.diff(indptr))
    ln = np.sqrt(((pos[nbr] - pos[owner]) ** 2).sum(axis=1))
    lo = hrest * mtab[hmat, _CLO]
    hi = hrest * mtab[hmat, _SHI]
    g = np.minimum(hi - ln, ln - lo) * (1.0 - 1e-6)
    out = np.full(n, np.inf)
    np.minimum.at(out, owner, g)
    return out


def _morton(pos: np.ndarray) -> np.ndarray:
    """(N,) uint64 Morton (Z-order) codes of positions quantised to 21 bits per axis."""
    lo = pos.min(axis=0)
    ext = float((pos.max(axis=0) - lo).max()) or 1.0
    q = np.floor((pos - lo) / ext * (2**21 - 1)).astype(np.uint64)
    code = np.zeros(pos.shape[0], dtype=np.uint64)
    for axis in range(3):
        x = q[:, axis] & np.uint64(0x1FFFFF)
        x = (x | (x << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
        x = (x | (x << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
        x = (x | (x << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
        x = (x | (x << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
        x = (x | (x << np.uint64(2))) & np.uint64(0x1249249249249249)
        code |= x << np.uint64(axis)
    return code


# --------------------------------------------------------------------------- solving

_ERRORS = {
    -1: "driven[{i}] = {v} is not a node index (0..{n1})",
    -2: "node {v} is driven twice (driven[{i}])",
    -3: "target {i} (node {v}) is not finite",
    -4: "constrained[{i}] = {v} is not a node index (0..{n1})",
    -5: "node {v} is both driven and constrained",
}


_I64 = np.dtype(np.int64)
_F64 = np.dtype(np.float64)


def _is_array(x, dtype: np.dtype, ndim: int) -> bool:
    """Whether ``x`` is already what the kernel takes: a C-contiguous ndarray of ``dtype``
    (native int64 or float64) with ``ndim`` axes. Such input skips the conversions of
    :func:`_boundary` and :func:`_targets` (which would return it unchanged: the same
    object, no copy), a few microseconds of a solve's fixed cost."""
    return (type(x) is np.ndarray and x.dtype is dtype and x.ndim == ndim
            and x.flags.c_contiguous)


def _boundary(driven, constrained) -> tuple[np.ndarray, np.ndarray]:
    """Driven and constrained as 1-D int64 arrays (the kernel checks the indices)."""
    if _is_array(driven, _I64, 1):
        d = driven
    else:
        if np.ndim(driven) > 1:
            raise SolverError(
                f"driven must be a 1-D array of node indices, got shape {np.shape(driven)}")
        d = _index_array(driven, "driven").reshape(-1)
    if _is_array(constrained, _I64, 1):
        return d, constrained
    c = _index_array(constrained, "constrained")
    if c.ndim != 1:
        raise SolverError(f"constrained must be a 1-D array of node indices, got shape {c.shape}")
    return d, c


def _targets(targets, shape) -> np.ndarray:
    if _is_array(targets, _F64, 2) and targets.shape == shape:
        return targets
    t = _floats(targets, "targets")
    if t.size == 0 and shape[-2] == 0:
        t = t.reshape(shape)
    if t.shape != shape:
        raise SolverError(f"targets must have shape {shape}, got {t.shape}")
    return np.ascontiguousarray(t)


def _workspace(lattice: Lattice) -> tuple:
    """The kernel's scratch arrays (internal numbering), cached on the lattice.

    A solve takes them (so a concurrent solve of the same lattice allocates its own) and
    gives them back with :func:`_release`; no result refers to them. ``stamp`` and
    ``clock`` keep their contents from solve to solve (see :func:`_propagate`).
    """
    ws = lattice._scratch.pop("ws", None)
    if ws is None:
        n = lattice.n_nodes
        itype = lattice.nbr.dtype
        ws = (np.empty(n, dtype=np.int32), np.empty(n, dtype=itype), np.empty((n, 3)),
              np.empty(n, dtype=itype), np.empty(n, dtype=itype), np.zeros(n, dtype=np.int64),
              np.zeros(1, dtype=np.int64), np.empty(n, dtype=np.int32))
    return ws


def _release(lattice: Lattice, ws: tuple) -> None:
    lattice._scratch["ws"] = ws


#: The holds the paper's law passes (it reads none): empty placeholders, shared.
_NO_HOLD = (np.zeros(0), np.zeros(0, dtype=np.int64))


def _lattice_args(lattice: Lattice) -> tuple:
    """The kernel's first arguments, the lattice's arrays (:func:`_propagate`), as one tuple
    kept on the lattice (its fields are never reassigned: it is frozen, and
    :meth:`Lattice.with_materials` makes a new one with a new scratch)."""
    args = lattice._scratch.get("args")
    if args is None:
        args = (lattice._pos, lattice.indptr, lattice.nbr, lattice._hrest, lattice._hmat,
                lattice._mtab, lattice._gap, lattice._node_rank, lattice.positions)
        lattice._scratch["args"] = args
    return args


def _hold_for(lattice: Lattice, d: np.ndarray, c: np.ndarray, groups) -> tuple[np.ndarray, np.ndarray]:
    """The consistent law's holds for this boundary pattern: (``hold``, ``info``) of
    :func:`_group_holds` (internal numbering); with one body :func:`_rule2_holds`' ``hold``
    and an empty ``info`` (the one-body kernels read none).

    They depend only on the lattice, the constrained nodes and (with ``groups``, rule 5)
    the driven nodes and their bodies, not on the targets, so the last pattern's are kept
    on the lattice (an interactive drag, the frames of :func:`animate` and repeated plans
    on one model keep their pattern). Without ``groups`` every driven node is one body and
    only the constrained nodes hold (rule 2); the driven nodes give rule 2's distance to
    the own bone, so the key is both sets. Indices out of range give placeholders (the kernel reports them).
    """
    key = (c.tobytes(), d.tobytes()) if groups is None else (c.tobytes(), d.tobytes(), groups.tobytes())
    kept = lattice._scratch.get("hold")
    if kept is not None and kept[0] == key:
        return kept[1], kept[2]
    n = lattice.n_nodes
    hold = np.empty(0)
    info = np.empty(0, dtype=np.int64)
    if (d.size and (d.min() < 0 or d.max() >= n)) or (c.size and (c.min() < 0 or c.max() >= n)):
        return hold, info
    if groups is None:
        gid = np.zeros(d.size, dtype=np.int64)
        ng = 1
    else:
        uniq, gid = np.unique(groups, return_inverse=True)
        gid = np.ascontiguousarray(gid.reshape(-1), dtype=np.int64)
        ng = max(1, int(uniq.size))
    rank = lattice._node_rank
    hold = np.empty((ng + 2) * n)  # a distance per body, the fixed nodes and any driven node
    if ng == 1:  # rule 2 alone: the kernel reads no info (an empty one selects its kernel)
        info = np.zeros(0, dtype=np.int64)
        _rule2_holds(np.ascontiguousarray(rank[d]), np.ascontiguousarray(rank[c]), lattice.indptr,
                     lattice.nbr, lattice._hrest, hold, np.empty(n, dtype=np.int32),
                     np.empty(n, dtype=np.int64))
    else:
        info = np.empty((ng + 2) * n, dtype=np.int64)
        _group_holds(np.ascontiguousarray(rank[d]), gid, ng, np.ascontiguousarray(rank[c]),
                     lattice.indptr, lattice.nbr, lattice._hrest, hold, info, np.empty(n),
                     np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int32),
                     np.empty(n, dtype=np.int64))
        hold = np.concatenate([hold, _cut_weights(hold, info, n, ng)])  # rule 6's weights, after the holds
    lattice._scratch["hold"] = (key, hold, info)
    return hold, info


#: Rule 6: the width of the transition over a cut in units of the tissue's depth (the
#: strip solution's layer thickness; chosen by measurement against the elastic engine).
CUT_WIDTH = 2.0
#: Rule 6: shares below this are left out (an offset under 1e-4 of the move; most nodes
#: lie far from every cut, so the kernel then skips them).
CUT_FLOOR = 1e-4


def _cut_weights(hold: np.ndarray, info: np.ndarray, n: int, ng: int) -> np.ndarray:
    """Rule 6's weights (internal numbering, ``(n, ng)`` raveled), from the holds of
    :func:`_group_holds`: for node ``i`` and each body ``g`` but its own,
    ``c = w_g / (1 + sum_h w_h)`` with ``w = lam / (1 - lam)`` (with two bodies
    ``c = lam``) and ``lam = (2 / pi) atan(exp(-pi x / (2 W z)))``: ``z`` the node's
    depth (the distance along the springs to the nearest bone, driven or constrained),
    ``x`` how much farther body ``g``'s nearest node is than the nearest driven node,
    ``W`` = :data:`CUT_WIDTH`. 0 for its own body and where ``g`` or no bone is reached."""
    gg = ng + 1
    own = hold[gg * n:(gg + 1) * n]  # the distance to the nearest driven node
    hh = hold[:gg * n].reshape(n, gg)
    depth = np.minimum(own, hh[:, ng])  # ... or constrained one
    ok = np.isfinite(depth) & (depth > 0.0)
    lam = np.zeros((n, ng))
    with np.errstate(over="ignore", invalid="ignore"):
        x = np.maximum(hh[ok, :ng] - own[ok, None], 0.0) / depth[ok, None]
        lam[ok] = (2.0 / np.pi) * np.arctan(np.exp(-np.pi * x / (2.0 * CUT_WIDTH)))
    lam[~np.isfinite(lam) | (lam < CUT_FLOOR)] = 0.0  # below 1e-4 of the move: left out
    mine = info[:n]
    rows = np.flatnonzero(mine >= 0)
    lam[rows, mine[rows]] = 0.0
    lam[mine < 0] = 0.0  # no driven node reaches it (the kernel skips it too)
    w = lam / (1.0 - lam)
    return np.ascontiguousarray((w / (1.0 + w.sum(axis=1, keepdims=True))).ravel())


def _rigidity(lattice: Lattice, hold: np.ndarray) -> np.ndarray:
    """Rule 2 with one body: each half-edge's ``1 - alpha`` times its hold share
    (:func:`_rule2_rigidity`) from the holds of :func:`_hold_for`, kept on the lattice for
    the hold array it was made from (the last boundary pattern's). Empty where the
    holds are (a boundary the kernel refuses before it reads them)."""
    kept = lattice._scratch.get("rigidity")
    if kept is not None and kept[0] is hold:
        return kept[1]
    if hold.shape[0] < 2 * lattice.n_nodes:
        return np.zeros(0)
    out = np.empty(lattice.nbr.shape[0])
    _rule2_rigidity(lattice.indptr, lattice.nbr, lattice._hrest, lattice._hmat, lattice._mtab, hold, out)
    lattice._scratch["rigidity"] = (hold, out)
    return out


def _visits(lattice: Lattice, hold: np.ndarray, d: np.ndarray, c: np.ndarray, level=None,
            queue=None) -> np.ndarray:
    """Rule 2 with one body: the rigidity of each active spring in the order the kernel
    visits them (:func:`_visit_rigidity`: :func:`_rigidity`'s values, made for the active
    springs only), kept on the lattice for the hold array it was made from (the boundary
    pattern of ``d`` and ``c``, as :func:`_hold_for` keys it). Empty where the holds are
    (a boundary the kernel refuses before it reads them). ``level``, ``queue``: (N,)
    workspaces (the kernel's, whose start resets them), or None for new ones. The
    sequence is a view of an array of one slot per half-edge (not copied)."""
    kept = lattice._scratch.get("visits")
    if kept is not None and kept[0] is hold:
        return kept[1]
    n = lattice.n_nodes
    if hold.shape[0] < 2 * n:
        return np.zeros(0)
    rank = lattice._node_rank
    out = np.empty(_VISIT * lattice.nbr.shape[0])
    m = _visit_rigidity(lattice.indptr, lattice.nbr, lattice._hrest, lattice._hmat, lattice._mtab,
                        hold, np.ascontiguousarray(rank[d]), np.ascontiguousarray(rank[c]),
                        np.empty(n, dtype=np.int32) if level is None else level,
                        np.empty(n, dtype=lattice.nbr.dtype) if queue is None else queue, out)
    out = out[:_VISIT * m]
    lattice._scratch["visits"] = (hold, out)
    return out


def _plan(lattice: Lattice, hold: np.ndarray, d: np.ndarray, c: np.ndarray, level=None,
          queue=None) -> tuple[np.ndarray, np.ndarray] | None:
    """Rule 2 with one body (translations, ``anchor=True``): the wavefront's plan for the
    boundary pattern of ``d`` and ``c`` (:func:`_plan_wave`), as (``pf``, ``pi``) for
    :func:`_propagate_planned`, kept on the lattice for the hold array it was made from
    (as :func:`_visits`). None where the holds are placeholders (a boundary the kernel
    refuses before it reads a plan). ``level``, ``queue``: (N,) workspaces or None."""
    kept = lattice._scratch.get("plan")
    if kept is not None and kept[0] is hold:
        return kept[1]
    n = lattice.n_nodes
    if hold.shape[0] < 2 * n:
        return None
    rank = lattice._node_rank
    mh = lattice.nbr.shape[0]
    pf = np.empty((_VISIT + 1) * mh + n)  # each section of its largest size: no copies
    pi = np.empty(4 + 5 * n + 3 + 2 * mh, dtype=np.int64)
    _plan_wave(lattice.indptr, lattice.nbr, lattice._hrest, lattice._hmat, lattice._mtab, hold,
               np.ascontiguousarray(rank[d]), np.ascontiguousarray(rank[c]),
               np.empty(n, dtype=np.int32) if level is None else level,
               np.empty(n, dtype=np.int64) if queue is None or queue.dtype != np.int64 else queue,
               pf, pi)
    out = (pf, pi)
    lattice._scratch["plan"] = (hold, out)
    return out


def _run(lattice: Lattice, d, t, c, sweeps: int, anchor: bool, law: int, disp, pos,
         level, rot_in=None, groups=None) -> tuple[int, int]:
    """One kernel run: ``disp`` (internal numbering), ``pos`` and ``level`` (user's) are
    written; returns (steps, sweeps). ``rot_in``: (K, 3) rotation vectors of the driven
    nodes, or None; only the consistent law reads them (rule 4, its own compiled kernel),
    so a translation runs the same kernel as before. ``groups``: (K,) body of each driven
    node, or None (one body); only the consistent law reads them (rule 5)."""
    if law == 1:
        hold, info = _hold_for(lattice, d, c, groups)
    else:
        hold, info = _NO_HOLD
    ws = _workspace(lattice)
    try:
        lev_i, queue, corr, chk, moved, stamp, clock, hop = ws
        many = law == 1 and info.shape[0] > 3 * lattice._node_rank.shape[0]  # several bodies hold (rule 5)
        plan = None
        if law == 1 and not many and rot_in is None and anchor:  # the wavefront's plan
            plan = _plan(lattice, hold, d, c, lev_i, queue)
        elif law == 1 and not many:  # one body: the kernel reads rule 2 per active spring
            hold = _visits(lattice, hold, d, c, lev_i, queue)
        if plan is not None:
            code, a, b = _propagate_planned(*_lattice_args(lattice), d, t, c, sweeps, lev_i, disp,
                                            queue, corr, chk, moved, stamp, clock, plan[0],
                                            plan[1], pos, level)
        elif rot_in is not None and law == 1:
            args = _lattice_args(lattice) + (d, t, c, sweeps, anchor, lev_i, disp, queue, corr, chk,
                                             moved, stamp, clock, hold, info, pos, level)
            turning = _propagate_turning_bodies if many else _propagate_turning
            rot = np.empty((lattice.n_nodes, 3))
            code, a, b = (turning(*args, rot_in, rot, np.empty((lattice.n_nodes, 4))) if many
                          else turning(*args, rot_in, rot))
        else:
            args = _lattice_args(lattice) + (d, t, c, sweeps, anchor, lev_i, disp, queue, corr, chk,
                                             moved, stamp, clock, hold, info, pos, level)
            if many:
                code, a, b = _propagate_bodies(*args, np.empty((lattice.n_nodes, 4)))
            else:
                code, a, b = _KERNELS[law](*args)
    finally:
        _release(lattice, ws)
    if code == -6:  # an internal error: the rigidities or plan were not made for this wavefront
        raise SolverError(f"internal error: the wavefront's rigidities or plan were not made "
                          f"for this boundary ({a}, {b})")
    if code < 0:
        arr = c if code in (-4, -5) else d
        raise SolverError(_ERRORS[code].format(i=a, v=int(arr[a]), n1=lattice.n_nodes - 1))
    return a, b


def _groups(groups, k: int, name: str = "groups"):
    """(K,) int64 bodies of the driven nodes, checked, or None."""
    if groups is None:
        return None
    g = _index_array(groups, name).reshape(-1) if np.size(groups) else np.zeros(0, dtype=np.int64)
    if np.ndim(groups) > 1 or g.shape != (k,):
        raise SolverError(f"{name} must have shape ({k},), got {np.shape(groups)}")
    return np.ascontiguousarray(g)


def _law(law: str) -> int:
    """The kernel's code of a law name (:data:`LAWS`)."""
    try:
        return LAWS.index(law)
    except ValueError:
        raise SolverError(f"law must be one of {', '.join(LAWS)}; got {law!r}") from None


def _check_sweeps(sweeps: int | None, law: str = DEFAULT_LAW) -> int:
    """The per-step cap: ``sweeps`` checked, or the law's default (:data:`LAW_SWEEPS`)."""
    if sweeps is None:
        return LAW_SWEEPS.get(law, DEFAULT_SWEEPS)
    try:
        ok = int(sweeps) == sweeps and sweeps >= 0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise SolverError(f"sweeps must be a non-negative integer, got {sweeps!r}")
    return int(sweeps)


def _rotations(rotations, k: int, name: str = "rotations"):
    """(K, 3) float64 rotation vectors, checked, or None (also where every one is zero:
    a translation, which rule 4's kernel solves with the translation's arithmetic, bit
    for bit, so the translation kernel, without rule 4's bookkeeping, solves it)."""
    if rotations is None:
        return None
    r = _floats(rotations, name)
    if r.shape != (k, 3):
        raise SolverError(f"{name} must have shape ({k}, 3), got {r.shape}")
    if not np.isfinite(r).all():
        raise SolverError(f"{name} must be finite")
    if not r.any():
        return None
    return np.ascontiguousarray(r)


def solve(lattice: Lattice, driven, targets, constrained=(), *,
          sweeps: int | None = None, anchor: bool = True, law: str = DEFAULT_LAW,
          rotations=None, groups=None) -> MSCResult:
    """Solve the lattice from its rest state with the ``driven`` nodes moved to ``targets``.

    Parameters
    ----------
    lattice : Lattice
        The spring lattice (:func:`make_lattice`).
    driven : (K,) array of int
        Distinct node indices moved to ``targets`` (the bone attachment nodes of a moved
        segment, or a grabbed point).
    targets : (K, 3) array of float
        Positions of the driven nodes in mm.
    constrained : (C,) array of int, optional
        Node indices that never move (attachment nodes of bone that stays); disjoint from
        ``driven``.
    sweeps : int, optional
        Maximum correction sweeps per wavefront step (rule 6's sweeps over the whole
        tissue, with several ``groups``, at most :data:`SETTLE_SWEEPS` times as many).
        Default: the law's, :data:`LAW_SWEEPS` (the paper's law 100; the consistent law
        10000, a safety net: rule 7 ends its sweeps when the limits are met or the
        springs' excess over them stops falling).
    anchor : bool, optional
        Constrained nodes propose "stay at rest" to their semi-active neighbours (the
        default; see the module notes). ``False`` is the paper's rule.
    law : {"consistent", "paper"}, optional
        The propagation law (module notes): ``"consistent"`` (the default: no overshoot,
        rigidity per unit of distance to the fixed nodes, stiffness-weighted mean) or
        ``"paper"`` (the paper's literal rule).
    rotations : (K, 3) array of float, optional
        The rotation of the body each driven node moves with, as a rotation vector (unit
        axis times angle, radians; e.g. the bone segment's rotation). The consistent law
        then turns the rigid vector with it (module notes, rule 4); the paper's law
        ignores it. None (the default) is the translation-only rigid vector.
    groups : (K,) array of int, optional
        The body each driven node moves with (e.g. its bone segment's number; any
        integers, equal for nodes of one body). The consistent law then holds the tissue
        over a body by the nodes of the other bodies as well as by the constrained ones,
        and keeps it with where they go (module notes, rule 5): a body at rest
        (targets = rest positions) holds like constrained nodes, and the answer is
        continuous in every body's move. The paper's law ignores it. None (the default):
        one body, held by the constrained nodes only.

    Returns
    -------
    MSCResult
        Positions (mm), displacement (mm), wavefront levels, spring strains and the
        springs left outside their limits.

    Raises
    ------
    SolverError
        On bad input (an index out of range, a node driven twice or both driven and
        constrained, a non-finite target, a bad ``sweeps``), before any propagation.

    Examples
    --------
    A chain of three 1 mm springs along x, its first node pushed 0.5 mm along the chain:

    >>> import numpy as np
    >>> pos = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
    >>> lat = make_lattice(pos, [[0, 1], [1, 2], [2, 3]], alpha=1.0)
    >>> res = solve(lat, [0], [[0.5, 0.0, 0.0]])
    >>> res.positions[:, 0].tolist()     # alpha = 1: rigid, the chain moves 1:1
    [0.5, 1.5, 2.5, 3.5]
    >>> res.level.tolist(), res.steps, res.violated.size
    ([0, 1, 2, 3], 3, 0)

    With a soft material and the far end fixed, the paper's rule passes on a fraction of
    the move per spring; the consistent law (the default) holds only near the fixed node:

    >>> soft = make_lattice(pos, [[0, 1], [1, 2], [2, 3]], alpha=0.2, beta=5.0, d_max=0.3)
    >>> side = [[0.0, 0.3, 0.0]]
    >>> solve(soft, [0], side, [3]).displacement[:, 1].round(3).tolist()
    [0.3, 0.24, 0.024, 0.0]
    >>> solve(soft, [0], side, [3], law="paper").displacement[:, 1].round(3).tolist()
    [0.3, 0.057, 0.006, 0.0]
    """
    d, c = _boundary(driven, constrained)
    t = _targets(targets, (d.shape[0], 3))
    rot = _rotations(rotations, d.shape[0])
    grp = _groups(groups, d.shape[0])
    sweeps = _check_sweeps(sweeps, law)
    n = lattice._node_rank.shape[0]
    disp = _result_disp(lattice, n)
    pos = np.empty((n, 3))
    level = np.empty(n, dtype=np.int32)
    steps, nsw = _run(lattice, d, t, c, sweeps, bool(anchor), _law(law), disp, pos, level, rot, grp)
    res = MSCResult(lattice, pos, level, disp, steps, nsw)
    lattice._scratch["disp"] = (disp, weakref.ref(res))
    return res


def _result_disp(lattice: Lattice, n: int) -> np.ndarray:
    """The internal displacement array for a new result (:attr:`MSCResult.displacement` is
    gathered from it on first access): the last result's where that result is gone (no
    one else refers to the array: the property returns a copy), else a new one. A new
    array costs its page faults where it is large (two new (N, 3) arrays, each written
    once, 0.99 / 2.79 ms against 0.07 / 0.23 ms for one reused and written twice, at
    moon10 / face10 sizes; 2-core EPYC, medians of 200);
    the kernel reads no displacement it did not write (``benchmarks/msc_snapshot.py
    --nan-disp``), so whatever the array holds does not change a bit."""
    kept = lattice._scratch.pop("disp", None)
    if kept is not None and kept[1]() is None and kept[0].shape[0] == n:
        return kept[0]
    return np.empty((n, 3))


def animate(lattice: Lattice, driven, target_frames, constrained=(), *,
            sweeps: int | None = None, anchor: bool = True,
            law: str = DEFAULT_LAW, rotation_frames=None, groups=None) -> np.ndarray:
    """Solve one frame per driver pose (each frame from the rest state).

    Parameters
    ----------
    lattice : Lattice
        The spring lattice.
    driven : (K,) array of int
        Driven node indices (as for :func:`solve`).
    target_frames : (F, K, 3) array of float
        The driven nodes' positions in mm, one set per frame.
    constrained : (C,) array of int, optional
        Node indices that never move.
    sweeps, anchor, law
        As for :func:`solve`.
    rotation_frames : (F, K, 3) array of float, optional
        The driven nodes' rotation vectors per frame (``rotations`` of :func:`solve`).
    groups : (K,) array of int, optional
        The body of each driven node (as for :func:`solve`; the same in every frame).

    Returns
    -------
    (F, N, 3) float64 ndarray
        Node positions in mm; frame ``i`` equals ``solve(lattice, driven,
        target_frames[i], constrained).positions``.

    Examples
    --------
    >>> import numpy as np
    >>> lat = make_lattice(np.array([[0.0, 0, 0], [1, 0, 0]]), [[0, 1]], alpha=1.0)
    >>> animate(lat, [0], [[[0.0, 0.5, 0.0]], [[0.0, 1.0, 0.0]]])[:, 1].tolist()
    [[1.0, 0.5, 0.0], [1.0, 1.0, 0.0]]
    """
    d, c = _boundary(driven, constrained)
    tf = _floats(target_frames, "target_frames")
    if tf.ndim != 3 or tf.shape[1:] != (d.shape[0], 3):
        raise SolverError(f"target_frames must have shape (F, {d.shape[0]}, 3), got {tf.shape}")
    if not np.isfinite(tf).all():
        f = int(np.flatnonzero(~np.isfinite(tf).reshape(tf.shape[0], -1).all(axis=1))[0])
        raise SolverError(f"target_frames[{f}] is not finite")
    sweeps = _check_sweeps(sweeps, law)
    code = _law(law)
    grp = _groups(groups, d.shape[0])
    rf = None
    if rotation_frames is not None:
        rf = _floats(rotation_frames, "rotation_frames")
        if rf.shape != tf.shape:
            raise SolverError(f"rotation_frames must have shape {tf.shape}, got {rf.shape}")
    n = lattice.n_nodes
    out = np.empty((tf.shape[0], n, 3))
    disp = np.empty((n, 3))
    level = np.empty(n, dtype=np.int32)
    for f in range(tf.shape[0]):  # a loop over frames, not nodes
        rot = None if rf is None else _rotations(rf[f], d.shape[0], "rotation_frames")
        _run(lattice, d, np.ascontiguousarray(tf[f]), c, sweeps, bool(anchor), code, disp, out[f],
             level, rot, grp)
    return out


# --------------------------------------------------------------------------- warm-up


def warmup() -> float:
    """Compile (or load from numba's cache) every kernel; returns the seconds it took.

    Returns
    -------
    float
        Seconds taken.
    """
    t0 = time.perf_counter()
    pos = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0]])
    lat = make_lattice(pos, np.array([[0, 1], [1, 2], [2, 0]]))
    for law in LAWS:  # one compiled kernel per law
        solve(lat, np.array([0]), np.array([[0.1, 0.0, 0.0]]), np.array([2]), law=law)
    # the consistent law's default solve reads its wavefront's plan (_propagate_planned);
    # without anchors it finds the wavefront itself (_propagate_consistent)
    solve(lat, np.array([0]), np.array([[0.1, 0.0, 0.0]]), np.array([2]), anchor=False)
    # and the consistent law's kernel with rule 4 (rotating drivers)
    solve(lat, np.array([0]), np.array([[0.1, 0.0, 0.0]]), np.array([2]),
          rotations=np.array([[0.0, 0.0, 0.1]]))
    solve(lat, np.array([0, 1]), np.array([[0.1, 0.0, 0.0], [1, 0, 0]]), np.array([2]),
          groups=np.array([0, 1]))  # and the holds of several bodies (rule 5)
    solve(lat, np.array([0, 1]), np.array([[0.1, 0.0, 0.0], [1, 0, 0]]), np.array([2]),
          groups=np.array([0, 1]), rotations=np.array([[0.0, 0.0, 0.1], [0.0, 0.0, 0.0]]))
    return time.perf_counter() - t0
