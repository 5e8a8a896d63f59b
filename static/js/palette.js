// The colour palette is defined once, as custom properties in static/app.css (:root).
// Leaflet and the canvas need colour strings, so the properties are read here at run time.
const cache = new Map();

// the value of the custom property --`name` ("" when the stylesheet does not define it)
export function colour(name) {
  let v = cache.get(name);
  if (v === undefined) {
    v = getComputedStyle(document.documentElement).getPropertyValue(`--${name}`).trim();
    if (v) cache.set(name, v); // an empty answer is asked again (stylesheet not applied yet)
  }
  return v;
}

// a detection's colour by its relation (the wire value): --relation-<value>
export function hasRelationColour(relation) {
  return colour(`relation-${relation}`) !== "";
}

export function relationColour(relation) {
  return colour(`relation-${relation}`) || colour("relation-other");
}

// a camera-overlay line's colour by its item kind: --overlay-<kind>
export function overlayColour(kind) {
  return colour(`overlay-${kind}`) || colour("overlay-other");
}

// the chart's series colours, --series-1, --series-2, … as many as the stylesheet defines
export function seriesColours() {
  const out = [];
  for (let k = 1; colour(`series-${k}`); k++) out.push(colour(`series-${k}`));
  return out;
}
