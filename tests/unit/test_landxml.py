"""J-LandXML reader: good files, the zone check, and broken files refused with line and element."""

from __future__ import annotations

import numpy as np
import pytest

from daemon.shared.product_model import DesignFileError
from daemon.shared.product_model.landxml import TinSurface, read_landxml, write_landxml, zone_from_coordinate_system

HEAD = '<?xml version="1.0" encoding="UTF-8"?>\n<LandXML xmlns="http://www.landxml.org/schema/LandXML-1.2" version="1.2">\n'


def _doc(cs: str = '<CoordinateSystem horizontalCoordinateSystemName="9(X,Y)"/>', pnts: str | None = None,
         faces: str | None = None, surf_type: str = "TIN") -> str:
    pnts = pnts if pnts is not None else (
        '<P id="1">100.0 200.0 10.0</P>\n<P id="2">100.0 210.0 10.0</P>\n'
        '<P id="3">110.0 200.0 12.0</P>\n<P id="4">110.0 210.0 12.0</P>\n')
    faces = faces if faces is not None else '<F>1 3 4</F>\n<F>1 4 2</F>\n<F i="1">1 2 3</F>\n'
    return (HEAD + cs + "\n<Surfaces>\n<Surface name=\"design\">\n"
            f'<Definition surfType="{surf_type}">\n<Pnts>\n{pnts}</Pnts>\n<Faces>\n{faces}</Faces>\n'
            "</Definition>\n<SourceData/>\n</Surface>\n</Surfaces>\n<Alignments/>\n</LandXML>\n")


def _write(tmp_path, text: str):
    path = tmp_path / "d.xml"
    path.write_text(text, encoding="utf-8")
    return path


def test_reads_points_in_northing_easting_order_and_skips_invisible_faces(tmp_path):
    model = read_landxml(_write(tmp_path, _doc()), site_zone=9)
    s = model.surface()
    assert model.zone == 9
    assert s.name == "design"
    # "X Y H": X is the first number (northing), as LandXML's "north east elev"
    assert s.points_xyh[2].tolist() == [110.0, 200.0, 12.0]
    assert len(s.triangles) == 2 and s.invisible_faces == 1
    assert s.triangles[0].tolist() == [0, 2, 3]
    assert s.extent == (100.0, 110.0, 200.0, 210.0)
    assert "Alignments" in model.ignored and "Surfaces/Surface/SourceData" in model.ignored


def test_string_ids_are_mapped(tmp_path):
    pnts = '<P id="a">0 0 1</P>\n<P id="b">0 1 1</P>\n<P id="c">1 0 2</P>\n'
    s = read_landxml(_write(tmp_path, _doc(pnts=pnts, faces="<F>a c b</F>\n"))).surface()
    assert s.triangles.tolist() == [[0, 2, 1]]


@pytest.mark.parametrize("name, zone", [("9(X,Y)", 9), ("IX(X,Y)", 9), ("12(X,Y)", 12), ("第9系", 9),
                                        ("JGD2011 / Japan Plane Rectangular CS IX", 9), ("3", 3)])
def test_zone_forms(name, zone):
    assert zone_from_coordinate_system({"horizontalCoordinateSystemName": name})[0] == zone


def test_zone_from_epsg_and_disagreement():
    assert zone_from_coordinate_system({"epsgCode": "6677"})[0] == 9
    zone, warnings, error = zone_from_coordinate_system({"epsgCode": "2451"})
    assert zone == 9 and any("JGD2000" in w for w in warnings)
    assert "disagree" in zone_from_coordinate_system({"horizontalCoordinateSystemName": "9(X,Y)", "epsgCode": "6678"})[2]
    assert "Tokyo" in zone_from_coordinate_system({"horizontalDatum": "TD", "horizontalCoordinateSystemName": "9(X,Y)"})[2]


def test_zone_that_disagrees_with_site_is_refused_with_line(tmp_path):
    with pytest.raises(DesignFileError, match=r"d\.xml:3: <CoordinateSystem>: .*zone IX \(9\).*zone X \(10\)"):
        read_landxml(_write(tmp_path, _doc()), site_zone=10)


def test_no_zone_is_accepted_with_a_warning(tmp_path):
    model = read_landxml(_write(tmp_path, _doc(cs="")), site_zone=10)
    assert model.zone is None and any("no plane rectangular zone" in w for w in model.warnings)


@pytest.mark.parametrize("pnts, faces, pattern", [
    (None, "<F>1 3 9</F>\n", r':\d+: <F>: point id "9" not found'),
    ('<P id="1">0 0 1</P>\n<P id="2">0 1 1</P>\n<P id="1">1 0 2</P>\n', "<F>1 2 1</F>\n",
     r':10: <P id="1">: duplicate point id \(first at line 8\)'),
    (None, "<F>1 1 3</F>\n", r":\d+: <F>: degenerate face .* repeats a point"),
    ('<P id="1">0 0 1</P>\n<P id="2">1 1 1</P>\n<P id="3">2 2 5</P>\n', "<F>1 2 3</F>\n",
     r":\d+: <F>: degenerate face .*plan area"),
    ('<P id="1">0 0</P>\n', "<F>1 1 1</F>\n", r':8: <P id="1">: expected "X Y H"'),
    ('<P>0 0 1</P>\n', "", r":8: <P>: missing id"),
    (None, "<F>1 2</F>\n", r":\d+: <F>: expected 3 point ids"),
])
def test_broken_files_name_line_and_element(tmp_path, pnts, faces, pattern):
    with pytest.raises(DesignFileError, match=pattern):
        read_landxml(_write(tmp_path, _doc(pnts=pnts, faces=faces)))


def test_missing_id_error_names_the_faces_line(tmp_path):
    text = _doc(faces="<F>1 3 4</F>\n<F>1 4 7</F>\n")
    line = text.splitlines().index("<F>1 4 7</F>") + 1
    with pytest.raises(DesignFileError, match=rf"d\.xml:{line}: <F>"):
        read_landxml(_write(tmp_path, text))


def test_no_tin_and_malformed_xml_and_not_landxml(tmp_path):
    with pytest.raises(DesignFileError, match='no Surfaces/Surface/Definition with surfType="TIN"'):
        read_landxml(_write(tmp_path, _doc(surf_type="grid")))
    with pytest.raises(DesignFileError, match=r"d\.xml:\d+: not well-formed XML"):
        read_landxml(_write(tmp_path, _doc().replace("</Pnts>", "")))
    with pytest.raises(DesignFileError, match="root element is not <LandXML>"):
        read_landxml(_write(tmp_path, "<?xml version='1.0'?>\n<Other/>\n"))
    with pytest.raises(DesignFileError, match="only metric"):
        read_landxml(_write(tmp_path, _doc(cs="<Units><Imperial/></Units>")))


def test_write_read_round_trip(tmp_path):
    pts = np.array([[11534.628, 22623.192, 25.0], [11535.628, 22623.192, 24.5], [11534.628, 22624.192, 25.25]])
    path = tmp_path / "rt.xml"
    write_landxml(path, [TinSurface("t", pts, np.array([[0, 1, 2]]))], 9, date_iso="2025-01-01", time_iso="00:00:00",
                  comment="a -- comment")
    model = read_landxml(path, 9)
    assert model.zone == 9
    np.testing.assert_allclose(model.surface().points_xyh, pts, atol=5e-4)


def test_shipped_example_reads_in_zone_ix():
    from daemon.shared.product_model import example

    design = read_landxml("config/example-design.xml", 9).surface()
    terrain = read_landxml("config/example-terrain.xml", 9).surface()
    assert design.name == "trench design" and terrain.name == "present ground"
    x0, x1, y0, y1 = design.extent
    assert x0 <= example.MACHINE_X_M + 5 <= x1 and y0 <= example.MACHINE_Y_M <= y1


def test_text_that_is_not_numbers_is_refused_with_its_line(tmp_path):
    pnts = '<P id="1">0 0 1</P>\n<P id="2">0 1 x</P>\n<P id="3">1 0 2</P>\n'
    with pytest.raises(DesignFileError, match=r':9: <P id="2">: expected "X Y H"'):
        read_landxml(_write(tmp_path, _doc(pnts=pnts, faces="<F>1 2 3</F>\n")))
