// Small-area geometry for drawing: metre offsets to lat/lon, ellipses, view wedges.
const M_PER_DEG = 111320;

export function offset(lat, lon, east, north) {
  // the point `east`, `north` metres from (lat, lon); fine for a few kilometres
  return [lat + north / M_PER_DEG, lon + east / (M_PER_DEG * Math.cos((lat * Math.PI) / 180))];
}

export function ellipse(lat, lon, u) {
  // the 1-sigma ellipse as a polygon (semi axes in metres, azimuth of the major axis)
  const pts = [];
  const az = (u.azimuth_deg * Math.PI) / 180;
  for (let k = 0; k <= 36; k++) {
    const t = (k / 36) * 2 * Math.PI;
    const a = u.semi_major_m * Math.cos(t);
    const b = u.semi_minor_m * Math.sin(t);
    pts.push(offset(lat, lon, a * Math.sin(az) + b * Math.cos(az), a * Math.cos(az) - b * Math.sin(az)));
  }
  return pts;
}

export function wedge(lat, lon, azimuthDeg, fovDeg, radiusM) {
  // a pie slice from the camera along its view direction, as wide as its field of view
  const pts = [[lat, lon]];
  for (let k = 0; k <= 12; k++) {
    const a = ((azimuthDeg - fovDeg / 2 + (k / 12) * fovDeg) * Math.PI) / 180;
    pts.push(offset(lat, lon, radiusM * Math.sin(a), radiusM * Math.cos(a)));
  }
  return pts;
}
