"""J-LandXML / LandXML 1.2 TIN surfaces: a streaming reader and a writer.

J-LandXML is MLIT's Japanese profile of LandXML 1.2 for 3D design data (i-Construction). What
this module reads (docs/product-model.md has the full list of what it ignores):

- ``LandXML/Units/Metric`` (``linearUnit`` must be metres; ``Imperial`` is refused);
- ``LandXML/CoordinateSystem``: the plane rectangular zone, from ``horizontalCoordinateSystemName``
  in the J-LandXML form ``"9(X,Y)"`` (zone number, then the axis order), or a Roman numeral
  ``"IX(X,Y)"``, or an EPSG-style name ``"JGD2011 / Japan Plane Rectangular CS IX"``, or
  ``"第9系"``; or from ``epsgCode`` (6669-6687 JGD2011, 2443-2461 JGD2000; 30161-30179, the
  old Tokyo datum, is refused). ``horizontalDatum`` TD/Tokyo is refused, JGD2000 is accepted
  with a warning (the JGD2011 revision moved eastern Japan by up to metres in 2011).
- ``LandXML/Surfaces/Surface[@name]/Definition[@surfType="TIN"]``:
  ``Pnts/P[@id]`` with text ``"X Y H"`` and ``Faces/F`` with text ``"id id id"``; an ``F``
  with ``i="1"`` is an invisible face (a hole or the outside of the boundary) and is skipped.
  Definitions with another surfType (``grid``) are listed as ignored.

Coordinate order: LandXML 1.2 writes every coordinate text as "northing easting elevation"
(schema documentation of ``Start``/``PointType``: "north east" or "north east elev"); J-LandXML
keeps that order and calls it X Y H, X = northing and Y = easting of the plane rectangular zone.
That is exactly the site frame of `daemon.shared.geometry.frames` (X northing, Y easting, H), so points
are taken as they stand, no axis swap.

Refused, with the file, the line and the element: XML that is not well formed, a missing or
duplicate point id, a P or F whose text is not 3 numbers, a face naming a point id that does not
exist, a degenerate face (a repeated vertex, or a plan area below 1 mm^2: a vertical or
collapsed face has no height to give), a zone that disagrees with the site's, a file with no
TIN surface. Point ids are compared as integers when every id of a surface is an integer
(the common case; it keeps a 1 000 000-triangle file in tens of MB), else as strings.

Streaming: lxml ``iterparse`` delivering only the end events of the elements read, each P and F
cleared and removed once its id and text are kept; a surface's numbers are parsed in one numpy
call when its Definition ends. Memory is the texts of one surface plus the numpy arrays of the
result; line numbers are found by a second scan only when there is an error to report.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from daemon.shared.product_model import DesignFileError

# A face whose plan (X, Y) area is below this has no usable height (vertical or collapsed).
MIN_PLAN_AREA_M2 = 1e-6
LANDXML_NS = "http://www.landxml.org/schema/LandXML-1.2"

_ROMAN = ("I", "II", "III", "IV", "V", "VI", "VII", "VIII", "IX", "X",
          "XI", "XII", "XIII", "XIV", "XV", "XVI", "XVII", "XVIII", "XIX")
_ZONE_TOKEN = r"(\d{1,2}|[IVXivx]{1,5})"
_ZONE_FORMS = (
    re.compile(r"^\s*" + _ZONE_TOKEN + r"\s*(\(\s*[Xx]\s*,\s*[Yy]\s*\))?\s*$"),  # 9(X,Y), IX, 9
    re.compile(r"Plane\s+Rectangular\s+(?:CS|Coordinate\s+System)\s+" + _ZONE_TOKEN + r"\b", re.I),
    re.compile(r"第?\s*" + _ZONE_TOKEN + r"\s*系"),  # 第9系, IX系
)


@dataclass(frozen=True)
class TinSurface:
    """One TIN surface: points (N, 3) as X northing, Y easting, H [m] in the site frame;
    triangles (M, 3) indices into points (visible faces only)."""

    name: str
    points_xyh: np.ndarray
    triangles: np.ndarray
    invisible_faces: int = 0
    source_line: int = 0

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(X min, X max, Y min, Y max) of the points used by faces [m]."""
        used = self.points_xyh[np.unique(self.triangles)]
        return (float(used[:, 0].min()), float(used[:, 0].max()), float(used[:, 1].min()), float(used[:, 1].max()))

    @property
    def height_range(self) -> tuple[float, float]:
        used = self.points_xyh[np.unique(self.triangles)]
        return float(used[:, 2].min()), float(used[:, 2].max())


@dataclass
class LandXMLFile:
    """What a LandXML file held: its TIN surfaces, its zone (None if it names none), the
    CoordinateSystem's attributes, warnings (accepted but worth a look) and the names of the
    elements that were present but not read."""

    path: str
    surfaces: list[TinSurface]
    zone: int | None
    coordinate_system: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    ignored: list[str] = field(default_factory=list)

    def surface(self, name: str | None = None) -> TinSurface:
        """The surface called `name`, or the first TIN surface."""
        if name is None:
            return self.surfaces[0]
        for s in self.surfaces:
            if s.name == name:
                return s
        names = ", ".join(repr(s.name) for s in self.surfaces)
        raise DesignFileError(f"{self.path}: no TIN surface named {name!r} (surfaces: {names})")


# ----------------------------------------------------------------------------------------
# Zones


def _zone_number(token: str) -> int | None:
    t = token.strip().upper()
    n = int(t) if t.isdigit() else (_ROMAN.index(t) + 1 if t in _ROMAN else None)
    return n if n is not None and 1 <= n <= 19 else None


def zone_from_coordinate_system(attrs: dict[str, str]) -> tuple[int | None, list[str], str | None]:
    """(zone or None, warnings, error or None) from a CoordinateSystem's attributes."""
    found: dict[str, int] = {}
    warnings: list[str] = []
    name = attrs.get("horizontalCoordinateSystemName")
    if name is not None:
        for form in _ZONE_FORMS:
            m = form.search(name)
            if m and _zone_number(m.group(1)) is not None:
                found["horizontalCoordinateSystemName"] = _zone_number(m.group(1))
                break
        else:
            return None, warnings, f'horizontalCoordinateSystemName="{name}" names no plane rectangular zone 1-19'
    for key in ("name", "desc"):
        if key in attrs:
            m = _ZONE_FORMS[1].search(attrs[key])
            if m and _zone_number(m.group(1)) is not None:
                found[key] = _zone_number(m.group(1))
    epsg = attrs.get("epsgCode", "").strip()
    if epsg:
        code = int(epsg) if epsg.isdigit() else -1
        if 6669 <= code <= 6687:
            found["epsgCode"] = code - 6668
        elif 2443 <= code <= 2461:
            found["epsgCode"] = code - 2442
            warnings.append(f"epsgCode {code} is JGD2000; the site frame is JGD2011 (check the design's datum)")
        elif 30161 <= code <= 30179:
            return None, warnings, f'epsgCode="{epsg}" is the old Tokyo datum; convert the design to JGD2011'
        else:
            return None, warnings, f'epsgCode="{epsg}" is not a Japan Plane Rectangular CS'
    datum = attrs.get("horizontalDatum", "").strip().upper()
    if datum in ("TD", "TOKYO", "TOKYO DATUM"):
        return None, warnings, f'horizontalDatum="{attrs["horizontalDatum"]}" is the old Tokyo datum; convert the design to JGD2011'
    if datum == "JGD2000":
        warnings.append("horizontalDatum JGD2000; the site frame is JGD2011 (coordinates moved up to metres in 2011)")
    if len(set(found.values())) > 1:
        listed = ", ".join(f"{k} says {v}" for k, v in found.items())
        return None, warnings, f"zones disagree ({listed})"
    zone = next(iter(found.values()), None)
    vertical = attrs.get("verticalDatum", "").strip().upper().replace(" ", "")
    if vertical and vertical not in ("T.P", "T.P.", "TP"):
        warnings.append(f'verticalDatum="{attrs["verticalDatum"]}" is not T.P: heights differ from the site\'s orthometric H')
    return zone, warnings, None


# ----------------------------------------------------------------------------------------
# Reading


def _fail(path: str, line: int | None, what: str) -> DesignFileError:
    where = f"{path}:{line}" if line else path
    return DesignFileError(f"{where}: {what}")


_TAGS = ("{*}P", "{*}F", "{*}Definition", "{*}Surface", "{*}CoordinateSystem", "{*}Metric", "{*}Imperial")
_TOP = ("Units", "CoordinateSystem", "Surfaces")


def read_landxml(path: str | Path, site_zone: int | None = None) -> LandXMLFile:
    """Read every TIN surface of a (J-)LandXML file; with `site_zone`, refuse a file whose
    CoordinateSystem names another zone. `DesignFileError` (exit 2) names file, line and
    element of the first problem.

    Fast path: lxml delivers only the end events of the elements read (P, F, Definition, ...);
    a P or F keeps just its text and id until its Definition ends, then the whole surface is
    converted with numpy in one go. Line numbers are looked up again (`_locate`) only when
    something is wrong."""
    from lxml import etree

    path = str(path)
    surfaces: list[TinSurface] = []
    zone: int | None = None
    cs_attrs: dict[str, str] = {}
    warnings: list[str] = []
    ignored: set[str] = set()
    ids: list = []
    p_texts: list = []
    f_texts: list = []
    invisible = 0
    definitions = 0
    root = None
    try:
        context = etree.iterparse(path, events=("end",), tag=_TAGS, resolve_entities=False, huge_tree=True)
        for _, el in context:
            tag = el.tag
            name = tag[tag.rfind("}") + 1:]
            if name == "P":
                ids.append(el.get("id"))
                p_texts.append(el.text)
            elif name == "F":
                if el.get("i") == "1":
                    invisible += 1
                else:
                    f_texts.append(el.text)
            elif name == "Definition":
                surface_el = el.getparent()
                definitions += 1
                if root is None:
                    root = el.getroottree().getroot()
                if surface_el is not None and surface_el.tag.endswith("Surface"):
                    surf_name = surface_el.get("name") or f"surface {definitions}"
                    if (el.get("surfType") or "").strip().upper() == "TIN":
                        surfaces.append(_finish(path, definitions, surf_name, el.sourceline, ids, p_texts, f_texts, invisible))
                    else:
                        ignored.add(f"Surfaces/Surface/Definition[@surfType={el.get('surfType')!r}] ({surf_name})")
                    for child in surface_el:
                        child_name = child.tag[child.tag.rfind("}") + 1:] if isinstance(child.tag, str) else ""
                        if child_name and child_name != "Definition":
                            ignored.add(f"Surfaces/Surface/{child_name}")
                    for child in el:
                        child_name = child.tag[child.tag.rfind("}") + 1:] if isinstance(child.tag, str) else ""
                        if child_name and child_name not in ("Pnts", "Faces"):
                            ignored.add(f"Surfaces/Surface/Definition/{child_name}")
                ids, p_texts, f_texts, invisible = [], [], [], 0
            elif name == "CoordinateSystem":
                cs_attrs = dict(el.attrib)
                zone, cs_warnings, error = zone_from_coordinate_system(cs_attrs)
                warnings.extend(cs_warnings)
                if error:
                    raise _fail(path, el.sourceline, f"<CoordinateSystem>: {error}")
                if zone is not None and site_zone is not None and zone != site_zone:
                    raise _fail(path, el.sourceline,
                                f"<CoordinateSystem>: the design is in plane rectangular zone {_ROMAN[zone - 1]} ({zone}) "
                                f"but the site file says zone {_ROMAN[site_zone - 1]} ({site_zone})")
            elif name == "Imperial":
                raise _fail(path, el.sourceline, "<Units><Imperial>: only metric units are supported")
            elif name == "Metric":
                unit = (el.get("linearUnit") or "meter").strip().lower()
                if unit not in ("meter", "metre", "m"):
                    raise _fail(path, el.sourceline, f'<Metric linearUnit="{el.get("linearUnit")}">: linear unit must be meter')
            if name in ("P", "F"):
                el.clear()
                parent = el.getparent()
                while el.getprevious() is not None:
                    del parent[0]
            elif name in ("Definition", "Surface"):
                el.clear()
        root = context.root
    except etree.XMLSyntaxError as exc:
        raise _fail(path, exc.lineno, f"not well-formed XML: {exc.msg}") from exc
    except OSError as exc:
        raise _fail(path, None, f"cannot read: {exc}") from exc
    root_name = root.tag[root.tag.rfind("}") + 1:] if root is not None else ""
    if root_name != "LandXML":
        raise _fail(path, root.sourceline if root is not None else None, f"<{root_name}>: root element is not <LandXML>")
    for child in root:
        child_name = child.tag[child.tag.rfind("}") + 1:] if isinstance(child.tag, str) else ""
        if child_name and child_name not in _TOP:
            ignored.add(child_name)
    if not surfaces:
        raise _fail(path, root.sourceline, '<LandXML>: no Surfaces/Surface/Definition with surfType="TIN"')
    if zone is None:
        warnings.append("the file names no plane rectangular zone; the site's zone is assumed")
    return LandXMLFile(path, surfaces, zone, cs_attrs, warnings, sorted(ignored))


def _locate(path: str, definition: int, kind: str, k: int) -> int | None:
    """Line of the k-th P (kind "P") or visible F ("F") of the definition-th Definition."""
    from lxml import etree

    d, n = 0, -1
    for event, el in etree.iterparse(path, events=("start",), tag=("{*}Definition", "{*}P", "{*}F")):
        name = el.tag[el.tag.rfind("}") + 1:]
        if name == "Definition":
            d += 1
            n = -1
        elif d == definition and name == kind and not (kind == "F" and el.get("i") == "1"):
            n += 1
            if n == k:
                return el.sourceline
    return None


def _finish(path: str, definition: int, name: str, line: int, ids: list, p_texts: list, f_texts: list,
            invisible: int) -> TinSurface:
    n = len(ids)
    if n == 0:
        raise _fail(path, line, f"<Definition> of surface {name!r}: no points")
    where_p = lambda k: _locate(path, definition, "P", k)  # noqa: E731
    where_f = lambda k: _locate(path, definition, "F", k)  # noqa: E731
    if None in ids:
        k = ids.index(None)
        raise _fail(path, where_p(k), "<P>: missing id")
    if not f_texts:
        raise _fail(path, line, f"<Definition> of surface {name!r}: no visible faces")
    # numbers: one C-level parse for the whole surface; the slow per-element check only on error
    xyh = _parse_numbers(" ".join(t or "" for t in p_texts), float)
    if xyh.size != 3 * n or not np.all(np.isfinite(xyh)):
        for k, t in enumerate(p_texts):
            fields = (t or "").split()
            try:
                ok = len(fields) == 3 and all(np.isfinite(float(f)) for f in fields)
            except ValueError:
                ok = False
            if not ok:
                raise _fail(path, where_p(k), f'<P id="{ids[k]}">: expected "X Y H" (3 finite numbers), got {(t or "").strip()!r}')
    pts = xyh.reshape(n, 3)
    del xyh, p_texts
    # integer ids (the common case) parse in C; anything else falls back to string tokens
    int_ids = _parse_numbers(" ".join(ids), np.int64)
    faces = _parse_numbers(" ".join(t or "" for t in f_texts), np.int64)
    as_int = (int_ids.size == n and faces.size == 3 * len(f_texts)
              and all(pid.strip().lstrip("-").isdigit() for pid in ids[:: max(n // 1000, 1)]))
    tokens: list[str] = []
    if not as_int:
        tokens = " ".join(t or "" for t in f_texts).split()
        if len(tokens) != 3 * len(f_texts):
            for k, t in enumerate(f_texts):
                if len((t or "").split()) != 3:
                    raise _fail(path, where_f(k), f"<F>: expected 3 point ids, got {(t or '').strip()!r}")
        try:
            int_ids = np.array([int(pid) for pid in ids], dtype=np.int64)
            faces = np.array([int(tok) for tok in tokens], dtype=np.int64)
            as_int = True
        except (ValueError, OverflowError):
            as_int = False
    if as_int:
        faces = faces.reshape(-1, 3)
    if as_int:
        order = np.argsort(int_ids, kind="stable")
        sorted_ids = int_ids[order]
        dup = np.flatnonzero(sorted_ids[1:] == sorted_ids[:-1])
        if dup.size:
            second = order[dup + 1]
            k = int(second.min())
            first = int(order[dup[np.argmin(second)]])
            raise _fail(path, where_p(k), f'<P id="{ids[k]}">: duplicate point id (first at line {where_p(first)})')
        pos = np.minimum(np.searchsorted(sorted_ids, faces), n - 1)
        ok = sorted_ids[pos] == faces
        if not ok.all():
            bad = int(np.flatnonzero(~ok.all(axis=1))[0])
            raise _fail(path, where_f(bad), f'<F>: point id "{int(faces[bad][~ok[bad]][0])}" not found')
        tri = order[pos]
    else:
        index: dict[str, int] = {}
        for k, pid in enumerate(ids):
            key = pid.strip()
            if key in index:
                raise _fail(path, where_p(k), f'<P id="{pid}">: duplicate point id (first at line {where_p(index[key])})')
            index[key] = k
        tri = np.empty((len(f_texts), 3), dtype=np.int64)
        for k, token in enumerate(tokens):
            j = index.get(token)
            if j is None:
                raise _fail(path, where_f(k // 3), f'<F>: point id "{token}" not found')
            tri.flat[k] = j
    tri = np.ascontiguousarray(tri, dtype=np.int64)
    repeated = (tri[:, 0] == tri[:, 1]) | (tri[:, 1] == tri[:, 2]) | (tri[:, 0] == tri[:, 2])
    a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    area2 = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    degenerate = repeated | (np.abs(area2) < 2.0 * MIN_PLAN_AREA_M2)
    if degenerate.any():
        k = int(np.flatnonzero(degenerate)[0])
        why = "repeats a point" if repeated[k] else f"has a plan area of {abs(area2[k]) / 2:.2g} m^2 (vertical or collapsed)"
        raise _fail(path, where_f(k), f"<F>: degenerate face {(f_texts[k] or '').strip()!r} {why}")
    return TinSurface(name, np.ascontiguousarray(pts), tri, invisible, line)


def _parse_numbers(text: str, dtype) -> np.ndarray:
    """Whitespace-separated numbers parsed in C; an empty array when the text does not parse
    to its end (the caller's slow path then finds the element at fault)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return np.fromstring(text, dtype=dtype, sep=" ")
        except ValueError:
            return np.empty(0, dtype=dtype)


# ----------------------------------------------------------------------------------------
# Writing


def write_landxml(path: str | Path, surfaces: list[TinSurface], zone: int, *, date_iso: str, time_iso: str,
                  comment: str = "", application: str = "backhoe", vertical_datum: str = "T.P",
                  cg_points_xyh: np.ndarray | None = None) -> None:
    """Write TIN surfaces (and optionally CgPoints) as LandXML 1.2 with J-LandXML's
    CoordinateSystem form (JGD2011, ``horizontalCoordinateSystemName="<zone>(X,Y)"``).
    Coordinates in the LandXML order, X northing Y easting H, millimetre precision. The
    date and time of the root element are passed in (nothing here reads the clock)."""
    path = Path(path)
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write('<?xml version="1.0" encoding="UTF-8"?>\n')
        if comment:
            fh.write("<!--\n" + comment.replace("--", "- -").rstrip() + "\n-->\n")
        fh.write(f'<LandXML xmlns="{LANDXML_NS}" version="1.2" date="{date_iso}" time="{time_iso}" '
                 'language="japanese" readOnly="false">\n')
        fh.write('  <Units><Metric linearUnit="meter" areaUnit="squareMeter" volumeUnit="cubicMeter" '
                 'angularUnit="decimal degrees" directionUnit="decimal degrees"/></Units>\n')
        fh.write(f'  <CoordinateSystem name="site" horizontalDatum="JGD2011" verticalDatum="{vertical_datum}" '
                 f'horizontalCoordinateSystemName="{zone}(X,Y)" epsgCode="{6668 + zone}" '
                 f'desc="JGD2011 / Japan Plane Rectangular CS {_ROMAN[zone - 1]}"/>\n')
        fh.write(f'  <Application name="{application}" manufacturer="backhoe project" version="1"/>\n')
        if cg_points_xyh is not None:
            fh.write('  <CgPoints name="as-built points">\n')
            for k, (x, y, h) in enumerate(np.asarray(cg_points_xyh, dtype=float), start=1):
                fh.write(f'    <CgPoint name="{k}">{x:.3f} {y:.3f} {h:.3f}</CgPoint>\n')
            fh.write("  </CgPoints>\n")
        if surfaces:
            fh.write("  <Surfaces>\n")
        for s in surfaces:
            h = s.points_xyh[:, 2]
            fh.write(f'    <Surface name="{_xml_attr(s.name)}">\n')
            fh.write(f'      <Definition surfType="TIN" elevMax="{h.max():.3f}" elevMin="{h.min():.3f}">\n')
            fh.write("        <Pnts>\n")
            lines = [f'          <P id="{k}">{x:.3f} {y:.3f} {z:.3f}</P>\n'
                     for k, (x, y, z) in enumerate(s.points_xyh.tolist(), start=1)]
            fh.writelines(lines)
            fh.write("        </Pnts>\n        <Faces>\n")
            fh.writelines(f"          <F>{a + 1} {b + 1} {c + 1}</F>\n" for a, b, c in s.triangles.tolist())
            fh.write("        </Faces>\n      </Definition>\n    </Surface>\n")
        if surfaces:
            fh.write("  </Surfaces>\n")
        fh.write("</LandXML>\n")


def _xml_attr(text: str) -> str:
    return text.replace("&", "&amp;").replace('"', "&quot;").replace("<", "&lt;")
