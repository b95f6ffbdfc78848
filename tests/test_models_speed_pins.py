"""Closed-loop runs pinned to the numbers of the model code before its speed-up (issue 10).

The per-step model (inverse kinematics, Gamma, Lambda, M_u, D_u, controller law, plant
step, thrusters, measurement) was restructured for speed with its maths unchanged: the
runs below must reproduce, within round-off, what the code of commit 56b99e7 (pure
Python and numpy, before the change) produced. The 30 s runs are test_paper_setup's (made
once, shared); the short runs exercise what the paper's run leaves idle: a buoyancy offset
(vertical thrust, tilted thrusters, the tilt-rate limit), strong rust and a reversed
current, with another seed.
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest

from allocation import make_allocator
from models import (
    Controller,
    DivergenceError,
    Plant,
    SingularityError,
    ThrusterModel,
    UvmsModel,
    WorkspaceError,
    compute_dynamics,
    compute_kinematics,
    kernels,
    load_params,
    simulate,
)
from models.controller import reference_demand
from models.model import reference_dynamics, reference_kinematics
from models.plant import reference_check, reference_measure, reference_step
from models.trajectory import minimum_norm_path, reference_minimum_norm_path

# Recorded from the code of commit 56b99e7 (deterministic: two fresh processes agreed bit
# for bit). Rows are the samples T // 2 and T - 2 of each series.
PINNED: dict[str, dict] = {
    "fixed": {
        "summary": {
            "max_abs_tau": {"Fx": 1.3983729210186195, "Fy": 1.5643437171041406, "Fz": 0.0,
                            "Mx": 0.0, "My": 0.0, "Mz": 1.7134320602013042,
                            "W1": 0.5173261807793663, "W2": 1.0763288594211569,
                            "W3": 0.6037828120994473, "C1": 0.23377567936212304,
                            "C2": 0.6933440201497879, "C3": 0.7612878644986313},
            "max_abs_joint_tau": 1.0763288594211569,
            "max_abs_thrust_N": 2.457860013046183,
            "final_valve_error_deg": -0.2112834167517404,
            "final_valve_measured_error_deg": -0.2671316753340136,
            "max_valve_error_deg": 1.7887131979148336,
            "rms_valve_error_deg": 1.3351219166563966,
            "joint_torque_sq_sum": 52.00837668954991,
            "vehicle_force_sq_sum": 69.04431081512233,
            "failed_allocations": 0,
        },
        "rows": [15000, 29999],
        "q_u": [
            [-0.03764897849152772, -0.12675080286203264, 0.21863236919236945, 1.54485320453704],
            [-0.029191304317242046, -0.2893532674544823, 0.43385183187736925, 2.3525042736468342],
        ],
        "qd_u": [
            [-0.0017265612289777239, -0.012597019706216085, 0.018802923990451248,
             0.06593201493916594],
            [1.2148861953859269e-05, 1.3331832501890383e-05, 2.4002233479979072e-05,
             0.0026264354405928117],
        ],
        "tau": [
            [-1.1768373514143868, -1.2329177560865794, 0.0, 0.0, 0.0, 0.855510007292999,
             0.11142565033129569, 0.9685019418560481, 0.4481092384047068, -0.05900083842463188,
             0.6318772253076238, -0.7132100459740365],
            [-0.3524269310285204, -0.15516840108396918, 0.0, 0.0, 0.0, -0.039961240205848424,
             -0.043083323558996224, 0.17818979803031407, 0.2095701033910897, -0.054507263213371265,
             0.23292168855963252, -0.17185937980372298],
        ],
        "tau_applied": [
            [-1.3695658438591647, -1.2249038678449988, 0.0, 0.0, 0.0, 0.9168955291515243,
             0.12392732016132256, 0.8219751460112652, 0.3620355082296954, -0.04616004490050377,
             0.5371019097450216, -0.5926844884841913],
            [-0.3414098540719591, -0.14768634020906368, 0.0, 0.0, 0.0, -0.024130415192504147,
             -0.03596436516450459, 0.15626098054402834, 0.205550460938827, -0.05443476630289118,
             0.23367417666974072, -0.17247576085470973],
        ],
        "thruster_commands": [
            [0.6930975888598019, 1.5649020948339247, 0.7327524232951959, -0.13905208267892633, 0.0,
             0.0, 0.0, -0.0],
            [0.03644038858046718, 0.14616101721281588, -0.1030424555902145, -0.21276308422256324,
             0.0, 0.0, -0.0, -0.0],
        ],
        "valve_measured_deg": [88.52885175831548, 134.73273461202808],
    },
    "taguchi": {
        "summary": {
            "max_abs_tau": {"Fx": 10.4439102444014, "Fy": 4.547286983021354, "Fz": 0.0, "Mx": 0.0,
                            "My": 0.0, "Mz": 1.401037376381781, "W1": 0.47826535192598607,
                            "W2": 0.9926974465495376, "W3": 0.17847428543335342,
                            "C1": 0.12318141447184286, "C2": 0.05373463247160364,
                            "C3": 0.10867815752328536},
            "max_abs_joint_tau": 0.9926974465495376,
            "max_abs_thrust_N": 5.274008089868797,
            "final_valve_error_deg": -0.3923047869499146,
            "final_valve_measured_error_deg": -0.30810171193670044,
            "max_valve_error_deg": 1.7272539026158698,
            "rms_valve_error_deg": 1.42403982479889,
            "joint_torque_sq_sum": 21.489383346977597,
            "vehicle_force_sq_sum": 1855.863769061991,
            "failed_allocations": 0,
        },
        "rows": [15000, 29999],
        "q_u": [
            [-0.03766195500987003, -0.12677054766292578, 0.2193358932776218, 1.5433171309863876],
            [-0.029184838545720956, -0.28935107678275707, 0.43423928774121967, 2.3493445153207317],
        ],
        "qd_u": [
            [-0.0017239741634899077, -0.01259656077748907, 0.018785849785273045,
             0.065553736609056],
            [8.943492083487872e-06, 1.2612870129631644e-05, -2.23887618070978e-05,
             0.00296587034851083],
        ],
        "tau": [
            [-7.953251000849174, -3.681773673861352, 0.0, 0.0, 0.0, -0.649784171704067,
             -0.28067221574154105, 0.8675119153390579, -0.013038259227834732, 0.0708944708921265,
             0.016839189780215428, -0.04680232026077869],
            [-2.937157117960737, -0.6371663998997974, 0.0, 0.0, 0.0, -0.3205793123621292,
             -0.06429563110431384, 0.2301556350081218, 0.0451709897900947, 0.010327677759493229,
             0.00873736439395656, -0.011451580555796878],
        ],
        "tau_applied": [
            [-7.763165689533065, -3.517235435213463, 0.0, 0.0, 0.0, -0.2903610881186407,
             -0.2657038280090579, 0.7310908826975235, -0.05958394433501131, 0.08376261727866713,
             -0.026425492607935492, 0.007520877847416806],
            [-2.86350427725847, -0.5703368970863698, 0.0, 0.0, 0.0, -0.18998079375763166,
             -0.05658602980188932, 0.20398519035535967, 0.04183685571456049, 0.010067399476098773,
             0.009026589253836188, -0.011596005153189754],
        ],
        "thruster_commands": [
            [0.9687084820454485, 3.5721156136269197, -2.0516821015522257, -4.655089233133698, 0.0,
             0.0, -0.0, -0.0],
            [0.5460200897350624, 0.9965647718484288, -1.080318943671944, -1.5308636257853112, 0.0,
             0.0, -0.0, -0.0],
        ],
        "valve_measured_deg": [88.58130378626495, 134.69175940331766],
    },
    "qp": {
        "summary": {
            "max_abs_tau": {"Fx": 10.777849117717711, "Fy": 4.562463729798596, "Fz": 0.0,
                            "Mx": 0.0, "My": 0.0, "Mz": 1.2422860889588978,
                            "W1": 0.3106732311224744, "W2": 0.9821788503092158,
                            "W3": 0.1425050592812798, "C1": 9.968607395329891e-09,
                            "C2": 4.9727882460735395e-08, "C3": 4.291754541538976e-08},
            "max_abs_joint_tau": 0.9821788503092158,
            "max_abs_thrust_N": 5.40451434289982,
            "final_valve_error_deg": -0.38871876496517627,
            "final_valve_measured_error_deg": -0.2968709337465043,
            "max_valve_error_deg": 1.675915925172127,
            "rms_valve_error_deg": 1.424031977558437,
            "joint_torque_sq_sum": 21.150138732083505,
            "vehicle_force_sq_sum": 1992.0408384592931,
            "failed_allocations": 0,
        },
        "rows": [15000, 29999],
        "q_u": [
            [-0.037664352671851614, -0.12677224925399905, 0.21932988457301136, 1.5427153372829003],
            [-0.029180223938885155, -0.2893483318625738, 0.4342428031456231, 2.349407193162536],
        ],
        "qd_u": [
            [-0.001725848742103738, -0.012597842176810153, 0.01877500330155821,
             0.06559825750776695],
            [6.275372232348432e-06, 1.0643695418294677e-05, -1.928957344750184e-05,
             0.0028758989511464784],
        ],
        "tau": [
            [-7.898964493594077, -3.8220059292901944, 0.0, 0.0, 0.0, -0.6818375217652207,
             -0.1906383101824872, 0.8883705475301935, -0.012097653525527666,
             -3.885330903045143e-09, 3.830818305616369e-08, -3.374101463135333e-08],
            [-2.9715810654763413, -0.7456630510538582, 0.0, 0.0, 0.0, -0.38867322348331484,
             -0.08185528389126666, 0.2164869907408522, 0.04014088220623014, -5.496845661395543e-09,
             1.5573664371275025e-08, -9.688145486396167e-09],
        ],
        "tau_applied": [
            [-7.697305089111664, -3.6593160031440393, 0.0, 0.0, 0.0, -0.32476577879574453,
             -0.1775461517660814, 0.7498659325187953, -0.058550315665835975, 0.01118706425641591,
             -0.041878237067493176, 0.04967493557961559],
            [-2.8787456219635406, -0.6779860712659359, 0.0, 0.0, 0.0, -0.2567780981449295,
             -0.07413211759035093, 0.19160024962744604, 0.03687054951859193,
             -0.00019408746311710956, 0.0002107649400900745, -0.00011312503363993223],
        ],
        "thruster_commands": [
            [0.8732245889135719, 3.575790899249862, -2.009620458522272, -4.7121867688585635, 0.0,
             0.0, -0.0, -0.0],
            [0.463086508278954, 0.9903499081593882, -1.1108752140844782, -1.638138613964913, 0.0,
             0.0, -0.0, -0.0],
        ],
        "valve_measured_deg": [88.57302065844374, 134.70299373256293],
    },
    "short_fixed": {
        "summary": {
            "max_abs_tau": {"Fx": 0.6295079794543984, "Fy": 5.974056302113699, "Fz": 0.0,
                            "Mx": 0.0, "My": 0.0, "Mz": 6.473768297241327,
                            "W1": 0.5521013630753965, "W2": 0.6663272855608176,
                            "W3": 0.45936075611268634, "C1": 0.7850691652995253,
                            "C2": 0.618230572580574, "C3": 1.5306319771836459},
            "max_abs_joint_tau": 1.5306319771836459,
            "max_abs_thrust_N": 9.120841974791063,
            "final_valve_error_deg": -1.8649624377359377,
            "final_valve_measured_error_deg": -0.9845944279484513,
            "max_valve_error_deg": 1.9500791401228164,
            "rms_valve_error_deg": 1.2982298731158641,
            "joint_torque_sq_sum": 1.807195038784912,
            "vehicle_force_sq_sum": 12.417473225317401,
            "failed_allocations": 0,
        },
        "rows": [1000, 1999],
        "q_u": [
            [-0.0014181561566952434, -0.0011665814511124272, 0.0027046127624041367,
             0.7851671547073161],
            [-0.002709322053230933, -0.0035635669811798824, 0.008521734887057241,
             0.7877531461462919],
        ],
        "qd_u": [
            [-0.0037788401056471498, -0.00906105183380088, 0.02313519027825991,
             0.0026410414555608],
            [-0.00011951792598839771, -7.691217582225997e-06, -5.318014369300249e-05,
             0.0018677271904925458],
        ],
        "tau": [
            [-0.17794912241886315, -2.4368098435290904, 0.0, 0.0, 0.0, 2.420598665089055,
             0.2626155700373397, 0.3747438195784887, -0.06023750789293942, 0.37008988988744335,
             -0.08295303683414836, -0.6841999674143946],
            [0.09709437248820142, -2.175561566010025, 0.0, 0.0, 0.0, 2.091876438153686,
             0.15853982005243084, 0.3286292689703715, -0.19308299686591385, 0.4246362777455791,
             -0.21798362876251193, -0.5497937840135402],
        ],
        "tau_applied": [
            [0.12882885509966835, -2.1335911499961506, 0.10293396678924793, -0.4995396458288458,
             -0.2545752889035955, 2.362132335068351, 0.22841374238728218, 0.46220868590744457,
             -0.11530476922998198, 0.4526181004488842, -0.1177538485107423, -0.586015575629075],
            [0.353092489884162, -1.8763963967938562, 0.10293396678924793, -0.4995396458288456,
             -0.2545752889035955, 2.0521085225693088, 0.15643231870563776, 0.31839320774489893,
             -0.19557099314909093, 0.42596719545847017, -0.2221331665597888, -0.5457911994438214],
        ],
        "thruster_commands": [
            [5.146341816829622, 5.801132876559422, 5.738352776723147, 5.118008617366185,
             1.3317486932480103, 1.0390059954373452, 1.057906641860967, 1.355637393612483],
            [5.087541976445104, 5.580401235752813, 5.611226434872856, 5.100669831350996,
             1.3850184952369708, 1.1106621464732993, 1.0996990169591223, 1.3717895105021982],
        ],
        "valve_measured_deg": [45.88386958436507, 46.01531592273628],
    },
    "short_qp": {
        "summary": {
            "max_abs_tau": {"Fx": 14.890364741099186, "Fy": 17.052026205155126, "Fz": 0.0,
                            "Mx": 0.0, "My": 0.0, "Mz": 2.2023251893431115,
                            "W1": 0.06827466109407897, "W2": 0.717219579451734,
                            "W3": 0.03244923606764714, "C1": 9.59632627806715e-08,
                            "C2": 6.917112647940441e-08, "C3": 7.569657618642858e-08},
            "max_abs_joint_tau": 0.717219579451734,
            "max_abs_thrust_N": 12.108490622387965,
            "final_valve_error_deg": -1.8198564076813917,
            "final_valve_measured_error_deg": -1.233018206363134,
            "max_valve_error_deg": 1.9284475567572852,
            "rms_valve_error_deg": 1.2787658954027687,
            "joint_torque_sq_sum": 0.2758608127764684,
            "vehicle_force_sq_sum": 184.88291711295852,
            "failed_allocations": 0,
        },
        "rows": [1000, 1999],
        "q_u": [
            [-0.0015151573771716978, -0.0012952060341216891, -0.00041352477114197294,
             0.7854143661381838],
            [-0.0030424099564269965, -0.003813448631597825, 0.005388205325659133,
             0.7885396017888581],
        ],
        "qd_u": [
            [-0.005071189953142895, -0.010369967357344408, 0.015258713884828945,
             0.003383968046267422],
            [-0.0005588326458681554, 0.0002132415163680992, 0.001932050931418046,
             0.0026440515619660407],
        ],
        "tau": [
            [-0.04955229691362283, -4.284166259029623, 0.0, 0.0, 0.0, 1.7852334949559228,
             -0.0414712697165669, 0.45881659882953374, -0.019357810935544045,
             1.3364899242862443e-08, -4.918665951622843e-10, -1.4658266142656076e-08],
            [2.6165882551324464, -5.122712156363979, 0.0, 0.0, 0.0, 1.0544528613370785,
             -0.0409859812860121, 0.4187465655162301, -0.019522077766024618,
             2.4285642482130503e-08, -1.2541442848127454e-08, -1.2798652495340137e-08],
        ],
        "tau_applied": [
            [-1.2311465945565545, -10.47868894247769, -13.377110259330326, 1.1653440842408973,
             2.60367371185034, -1.036815964527941, -0.09493276840282189, 0.554696320180387,
             -0.069551588699329, 0.0029435628425240755, -0.04648573957394062, 0.04980662568295485],
            [-2.433154032869816, -9.203189402595552, -5.104434912374693, 0.6040998091775002,
             0.8494774308480294, -0.8865791872441859, -0.030976429929688847, 0.435405921622092,
             -0.04108646275849473, 0.02659787235930357, -0.00832574404168501,
             -0.011376635006060539],
        ],
        "thruster_commands": [
            [-5.0000089634328555, 5.841212942568454, 5.823175211100318, -5.000198077241309,
             -1.5689028200519135, 1.0274561578410557, 1.0326067578061457, -1.5618952998332112],
            [-5.333898584415687, 5.302299072913041, 6.169925741619712, -5.000005384452355,
             -1.215089734191151, 1.231494208637927, 0.9448047034144361, -1.5693287508992384],
        ],
        "valve_measured_deg": [45.60446987567367, 45.76669200581136],
    },
}

SHORT = {"trajectory.turn_deg": 2.0, "trajectory.ramp_time": 0.1,
         "thrusters.buoyancy_offset": 20.0, "plant.valve_rust.coulomb_scale": 2.5,
         "plant.current.velocity": [-0.10, 0.10]}
SERIES = ("q_u", "qd_u", "tau", "tau_applied", "thruster_commands", "valve_measured_deg")
# Round-off: a reordered sum changes a result by ~1e-16 relative; the closed loop carries
# it over 30 000 steps without amplifying it much (stable, damped). The vanishing joint
# torques of `qp` (tie-break dust, 1e-8 N m) are judged against the largest effort.
RTOL = 1e-9
_P = load_params()
# The tilt-rate limit per plant step (rad).
RATE_STEP = math.radians(_P["thrusters.max_tilt_rate_deg_per_s"]) * _P["simulation.plant_step"]


@cache
def run(name: str):
    """The pinned run ``name``: the paper's 30 s runs, or a 2 s ``short_*`` run."""
    if name.startswith("short_"):
        return simulate(name.removeprefix("short_"), duration=2.0, seed=3,
                        params=load_params(overrides=SHORT))
    from test_paper_setup import DURATION, paper_run

    assert DURATION == 30.0
    return paper_run(name)


@pytest.mark.parametrize("name", list(PINNED))
def test_summary_is_pinned_within_round_off(name):
    summary, pinned = run(name).summary, PINNED[name]["summary"]
    scale = max(pinned["max_abs_tau"].values())
    for actuator, value in pinned["max_abs_tau"].items():
        assert summary["max_abs_tau"][actuator] == pytest.approx(
            value, rel=RTOL, abs=RTOL * scale), actuator
    for key, value in pinned.items():
        if key != "max_abs_tau":
            assert summary[key] == pytest.approx(value, rel=RTOL, abs=1e-12), key
    # Quantities that are round-off themselves stay round-off: the closure (the model's)
    # and the allocation residual (the allocator's, whose own solver may change: within
    # a tenth of its 1e-8 relative demand tolerance at these demands of order 1-10).
    assert summary["max_constraint_violation"] < 1e-13
    assert summary["max_allocation_residual"] < 1e-9


@pytest.mark.parametrize("name", list(PINNED))
def test_series_are_pinned_within_round_off(name):
    result, pinned = run(name), PINNED[name]
    rows = pinned["rows"]
    assert rows[-1] == result.time.size - 2
    for series in SERIES:
        expected = np.asarray(pinned[series])
        actual = getattr(result, series)[rows]
        np.testing.assert_allclose(actual, expected, rtol=RTOL,
                                   atol=RTOL * np.abs(expected).max(), err_msg=series)


def test_short_runs_use_the_thrusters_vertical_path():
    """The short runs are worth pinning: the offset tilts the thrusters near 90 deg, the
    propellers reverse, and the commanded tilt outruns the tilt-rate limit (so the plant's
    held commands lag them)."""
    for name in ("short_fixed", "short_qp"):
        commands = run(name).thruster_commands
        assert np.abs(commands[:, 4:]).max() > math.radians(80), name
        assert np.any(commands[:, :4] < 0.0), name
        step = np.abs(np.diff(commands[:, 4:], axis=0))
        assert np.count_nonzero(step > RATE_STEP) > 100, name


# -- the compiled kernels against their Python references ----------------------------------

MODEL = UvmsModel.from_params()
RNG = np.random.default_rng(2024)
# Configurations around the valve turn, as in test_models_kinematics.
SAMPLES = [np.array([RNG.uniform(-0.03, 0.03), RNG.uniform(-0.05, 0.0), RNG.uniform(-0.1, 0.3),
                     math.radians(RNG.uniform(45.0, 135.0))]) for _ in range(6)]


@pytest.mark.parametrize("q_u", SAMPLES)
def test_compiled_kinematics_and_dynamics_match_the_reference(q_u):
    data = MODEL.create_data()
    compute_kinematics(MODEL, data, q_u)
    compute_dynamics(MODEL, data)
    reference = reference_kinematics(MODEL, q_u)
    # The same formulas in the same order: the kinematics agree bit for bit.
    for name in ("q_all", "Gamma", "Lambda"):
        np.testing.assert_array_equal(getattr(data, name), reference[name], err_msg=name)
    assert data.closure == reference["closure"]
    # K and the products M_u, D_u sum in another order than numpy's matmul.
    np.testing.assert_allclose(data.K, reference["K"], rtol=0, atol=1e-15)
    M_u, D_u = reference_dynamics(MODEL, reference["K"])
    np.testing.assert_allclose(data.M_u, M_u, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(data.D_u, D_u, rtol=1e-14, atol=1e-15)
    np.testing.assert_array_equal(data.M_u, data.M_u.T)


def _plant(seed: int, overrides: dict | None = None) -> Plant:
    params = load_params(overrides=overrides or {})
    plant = Plant(UvmsModel.from_params(params), np.random.default_rng(seed))
    plant.reset(SAMPLES[seed % len(SAMPLES)], RNG.normal(scale=0.05, size=4))
    plant.joint_torque[:] = RNG.normal(scale=0.5, size=6)
    return plant


def _plant_state(plant: Plant) -> dict[str, np.ndarray]:
    return {"q": plant.q.copy(), "qd": plant.qd.copy(), "held": plant.thruster_state.copy(),
            "applied": plant.applied.copy(), "joint": plant.joint_torque.copy()}


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("with_commands", [False, True])
def test_compiled_plant_step_and_measurement_match_the_reference(seed, with_commands):
    overrides = SHORT if seed % 2 else {}  # buoyancy offset, rust, current on odd seeds
    compiled, reference = _plant(seed, overrides), _plant(seed, overrides)
    reference.state[:] = compiled.state  # the same state, drawn once
    tau = RNG.normal(scale=[5, 5, 0, 0, 0, 1, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5])
    commands = (np.r_[RNG.uniform(-60, 60, 4), RNG.uniform(-2, 2, 4)] if with_commands
                else None)
    for plant in (compiled, reference):
        plant.update(0.0)
    measured = compiled.measure()
    expected = reference_measure(reference)
    np.testing.assert_allclose(measured[0], expected[0], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(measured[1], expected[1])
    got = compiled.step(tau, commands)
    want = reference_step(reference, tau, commands)
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-14)
    for name, value in _plant_state(reference).items():
        np.testing.assert_allclose(_plant_state(compiled)[name], value, rtol=1e-12,
                                   atol=1e-14, err_msg=name)
    # The step's compiled call went on to the new state: kinematics, dynamics and the
    # measurement (with the new joint load) that the next update and measure return.
    after = reference_kinematics(reference.model, reference.q)
    for name in ("q_all", "Gamma", "Lambda"):
        np.testing.assert_allclose(getattr(compiled.data, name), after[name], rtol=0,
                                   atol=1e-13, err_msg=name)
    M_u, _ = reference_dynamics(reference.model, after["K"])
    np.testing.assert_allclose(compiled.data.M_u, M_u, rtol=1e-12, atol=1e-14)
    reference.data.q_all[:] = after["q_all"]
    compiled.update(0.001)
    np.testing.assert_allclose(compiled.measure()[0], reference_measure(reference)[0],
                               rtol=0, atol=1e-14)
    assert abs(compiled.data.closure - after["closure"]) < 1e-15


def test_a_state_set_after_a_step_discards_the_steps_kinematics():
    plant = _plant(1)
    plant.update(0.0)
    plant.step(np.zeros(12))
    far = BAD_CONFIGURATIONS["outside"][0]
    plant.q = far  # the step's kinematics were of another state
    with pytest.raises(DivergenceError, match=r"t = 0\.0010 s: working arm.*outside"):
        plant.update(0.001)
    plant.reset(SAMPLES[2])
    plant.update(0.002)
    np.testing.assert_array_equal(plant.data.q_all,
                                  reference_kinematics(plant.model, SAMPLES[2])["q_all"])


def test_compiled_thrusters_match_the_scalar_reference():
    thrusters = ThrusterModel(load_params(overrides={"thrusters.buoyancy_offset": 20.0}))
    rng = np.random.default_rng(3)
    for with_commands in (False, True):
        wrench = rng.normal(scale=[30, 30, 10, 2, 2, 3])
        commands = np.r_[rng.uniform(-60, 60, 4), rng.uniform(-2, 2, 4)]
        previous = rng.uniform(-1, 1, 8)
        gain = rng.uniform(0.9, 1.1, 4)
        expected = thrusters.realize(wrench.tolist(), commands.tolist() if with_commands else None,
                                     previous.tolist(), 0.01, tuple(gain))
        held, out_commands, out_wrench = previous.copy(), np.zeros(8), np.zeros(6)
        kernels.realize(thrusters.kernel_constants, wrench, commands, with_commands, held, 0.01,
                        gain, out_commands, out_wrench)
        for got, want in zip((out_commands, held, out_wrench), expected, strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("q_u", SAMPLES[:3])
def test_compiled_demand_matches_the_reference(q_u):
    params = load_params()
    controller = Controller(UvmsModel.from_params(params), make_allocator("wpi"), 1)
    state = (q_u, RNG.normal(scale=0.05, size=4), q_u + RNG.normal(scale=0.01, size=4),
             RNG.normal(scale=0.05, size=4), RNG.normal(scale=0.1, size=4))
    u = controller.demand(*state)
    Gamma = controller.data.Gamma.copy()
    expected = reference_demand(controller, *state)
    np.testing.assert_allclose(u, expected, rtol=1e-13, atol=1e-15)
    np.testing.assert_array_equal(Gamma, controller.data.Gamma)
    # Lists and integers are converted, not refused.
    np.testing.assert_array_equal(controller.demand(*(list(a) for a in state)), u)
    assert controller.demand([0, 0, 0, 1], [0] * 4, [0, 0, 0, 1], [0] * 4, [0] * 4).shape == (4,)


def test_cholesky_fallback_is_the_general_solve():
    compiled, reference = _plant(0), _plant(0)
    reference.state[:] = compiled.state
    tau = np.linspace(-1.0, 1.0, 12)
    for plant in (compiled, reference):
        plant.update(0.0)
        plant.data.M_u[:] = np.diag([-1.0, 2.0, 3.0, 4.0])  # not positive definite
    compiled.step(tau)
    reference_step(reference, tau)
    np.testing.assert_allclose(compiled.qd, reference.qd, rtol=1e-13)
    np.testing.assert_allclose(compiled.q, reference.q, rtol=1e-13)


# -- bad input: the compiled path raises what the reference raises --------------------------

def _message(call) -> tuple[type, str]:
    with pytest.raises(ValueError) as caught:
        call()
    return type(caught.value), str(caught.value)


def _singular_configuration() -> np.ndarray:
    """The working wrist at full reach (q2 = 0), as in test_models_kinematics."""
    l1, l2, l3 = MODEL.link_lengths[0]
    qV = math.radians(90)
    target = MODEL.tool_targets(qV)[0]
    wrist = np.array(target[:2]) - l3 * np.array([math.cos(target[2]), math.sin(target[2])])
    x, y = wrist - (l1 + l2) * np.array([1.0, 0.0]) - np.array(MODEL.base[0])
    return np.array([x, y, 0.0, qV])


BAD_CONFIGURATIONS = {
    "non-finite": (np.array([np.nan, 0.0, 0.0, 1.0]), WorkspaceError),
    "infinite": (np.array([0.0, np.inf, 0.0, 1.0]), WorkspaceError),
    "outside": (np.array([-1.0, 0.0, 0.0, math.radians(45)]), WorkspaceError),
    "clamping outside": (np.array([-0.1, 0.4, 0.0, math.radians(90)]), WorkspaceError),
    "singular": (_singular_configuration(), SingularityError),
}


@pytest.mark.parametrize("case", list(BAD_CONFIGURATIONS))
def test_bad_configurations_raise_the_reference_error(case):
    q_u, error = BAD_CONFIGURATIONS[case]
    expected = _message(lambda: reference_kinematics(MODEL, q_u, 2.5))
    assert expected[0] is error
    assert expected[1].startswith("clamping arm") == (case == "clamping outside")
    data = MODEL.create_data()
    assert _message(lambda: compute_kinematics(MODEL, data, q_u, time=2.5)) == expected
    controller = Controller(MODEL, make_allocator("wpi"), 1)
    zeros = np.zeros(4)
    assert _message(lambda: controller.demand(q_u, zeros, zeros, zeros, zeros, 2.5)) == expected
    # The plant (its own perturbed geometry) wraps it in a DivergenceError naming the time.
    plant = Plant(MODEL, np.random.default_rng(0))
    plant.reset(q_u)
    kind, message = _message(lambda: plant.update(2.5))
    assert kind is DivergenceError
    on_plant = _message(lambda: reference_kinematics(plant.model, q_u, 2.5))
    assert message == f"run diverged at t = 2.5000 s: {on_plant[1]}"


def test_wrong_shapes_raise_value_errors():
    controller = Controller(MODEL, make_allocator("wpi"), 1)
    zeros = np.zeros(4)
    with pytest.raises(ValueError, match=r"shape \(4,\).*q \(3,\)"):
        controller.demand(np.zeros(3), zeros, zeros, zeros, zeros)
    with pytest.raises(ValueError, match=r"shape \(4,\).*qdd_d \(5,\)"):
        controller.demand(zeros, zeros, zeros, zeros, np.zeros(5))
    plant = Plant(MODEL, np.random.default_rng(0))
    plant.reset(SAMPLES[0])
    plant.update(0.0)
    with pytest.raises(ValueError, match=r"tau must have shape \(12,\)"):
        plant.step(np.zeros(11))
    with pytest.raises(ValueError, match=r"commands shape \(8,\)"):
        plant.step(np.zeros(12), np.zeros(7))
    with pytest.raises(ValueError, match=r"desired must have shape \(4,\)"):
        plant.check(np.zeros(3), 0.0, 0.2, 0.5)
    # A list tau is converted; the state moved and stays finite.
    before = plant.q.copy()
    plant.step([0.0] * 12)
    assert np.all(np.isfinite(plant.q)) and np.any(plant.q != before)


@pytest.mark.parametrize("case", ["fine", "non-finite", "position", "angle"])
def test_divergence_check_raises_the_reference_message(case):
    plant = Plant(MODEL, np.random.default_rng(0))
    plant.reset(SAMPLES[0])
    desired = SAMPLES[0].copy()
    if case == "non-finite":
        plant.qd[1] = np.nan
    elif case == "position":
        desired[1] += 0.25
    elif case == "angle":
        desired[3] -= 0.6
    arguments = (desired, 1.5, 0.2, 0.5)
    if case == "fine":
        plant.check(*arguments)
        reference_check(plant, *arguments)
        return
    expected = _message(lambda: reference_check(plant, *arguments))
    assert expected[0] is DivergenceError and "t = 1.5000 s" in expected[1]
    assert _message(lambda: plant.check(*arguments)) == expected


def test_kernels_are_compiled_once_when_a_model_is_made():
    """No run compiles in its loop: each kernel has its one signature, and another
    argument type is refused rather than compiled."""
    UvmsModel.from_params()
    for kernel in kernels.SIGNATURES:
        assert len(kernel.signatures) == 1, kernel
    with pytest.raises(TypeError):
        kernels.kinematics(MODEL.kernel_constants, np.zeros(kernels.D_SIZE, dtype=np.int64),
                           0.0, 0.0, 0.0, 1.0)
    assert all(len(kernel.signatures) == 1 for kernel in kernels.SIGNATURES)


def test_compiled_minimum_norm_path_matches_the_reference():
    start = np.array([0.0, 0.0, 0.0, math.radians(45.0)])
    valve, path = minimum_norm_path(MODEL, start, math.radians(90.0), 90)
    expected_valve, expected = reference_minimum_norm_path(MODEL, start, math.radians(90.0), 90)
    np.testing.assert_allclose(path, expected, rtol=0, atol=1e-14)
    np.testing.assert_allclose(valve, expected_valve, rtol=0, atol=1e-14)
    # Outside the workspace: the reference's error, naming the valve angle.
    far = load_params(overrides={"geometry.valve_centre": [1.55, 0.0]})
    model = UvmsModel.from_params(far)
    expected_error = _message(lambda: reference_minimum_norm_path(model, start, 1.0, 10))
    assert expected_error[0] is WorkspaceError and "qV = 45.000 deg" in expected_error[1]
    assert _message(lambda: minimum_norm_path(model, start, 1.0, 10)) == expected_error


# -- the benchmarks' time split and sweep speed-up (arithmetic only, no timing) ------------

def test_valve_time_split_and_share_target():
    from benchmarks.valve_bench import ALLOCATOR_SHARE_TARGETS, time_split

    summary = {"wall_time_s": 3.0, "allocator_time_s": 1.2, "n_steps": 60001}
    allocator, rest, per_step, ratio = time_split(summary)
    assert (allocator, ratio) == (1.2, 2.5)
    assert rest == pytest.approx(1.8)
    assert per_step == pytest.approx(1.8e6 / 60001)
    assert math.isnan(time_split({"wall_time_s": 3.0})[3])  # no allocator time recorded
    assert ALLOCATOR_SHARE_TARGETS["qp"] == 2.0


def test_pool_speedup_is_cpu_over_wall_split_into_busy_and_cpu_share():
    from benchmarks.valve_bench import pool_figures

    results = [{"task_wall_s": 2.0, "task_cpu_s": 1.5}] * 4
    pool = pool_figures(results, sweep_wall=5.0, workers=2, scheduler=None, load_before=1.0)
    assert pool["speedup"] == pytest.approx(6.0 / 5.0)
    assert pool["per_worker"] == pytest.approx(0.6)
    assert pool["busy"] == pytest.approx(8.0 / 10.0)
    assert pool["cpu_share"] == pytest.approx(0.75)
    assert pool["per_worker"] == pytest.approx(pool["busy"] * pool["cpu_share"])
    assert pool["met"] is False
    # More workers than tasks count as the tasks; a Dask cluster has no N here.
    assert pool_figures(results, 1.0, 8, None)["workers"] == 4
    on_dask = pool_figures(results, 1.0, None, "tcp://127.0.0.1:8786")
    assert on_dask["workers"] is None and on_dask["per_worker"] is None and on_dask["met"] is None
